"""Fusion over time: persistence out of view, free-space clearing by reliable pixels only, decay."""

import numpy as np
import pytest

from trustnav_mapping.config import MappingConfig
from trustnav_mapping.core import MappingCore
from trustnav_mapping.fusion import FusedMap
from trustnav_mapping.observation import Observation
from trustnav_mapping.synthetic import Box, BoxWorld

EYE = (4.0, 4.3, 1.5)
PILLAR_FACE = np.array([[5.95, 4.3, 1.5]])  # half a voxel in front of the pillar's -x face (x = 6)
PILLAR_SURFACE = np.array([[6.05, 4.3, 1.5]])  # the voxel holding that face
CRATE = Box((5.0, 4.0, 1.0), (5.4, 4.6, 2.0))


def hard_log_odds(core: MappingCore, points: np.ndarray) -> np.ndarray:
    return core.map.hard.reshape(-1)[core.map.flat_index(points)]


@pytest.fixture
def integrate(view):
    """integrate(core, world, target, stamp_s, reliability, eye, clear_free_space) -> LocalEsdf;
    reliability: "true" (the world's glass mask), a constant M, or "none" (depth only)."""

    def run(core, world, target, stamp_s, reliability="true", eye=EYE, **kwargs):
        return _integrate(view, core, world, target, stamp_s, reliability, eye, **kwargs)

    return run


def _integrate(view, core, world, target, stamp_s, reliability, eye, **kwargs):
    depth, m, K, T = view(world, eye, target)
    if reliability == "none":
        m = None
    elif reliability != "true":
        m = np.full_like(m, reliability)
    return core.update(depth, K, T, m, stamp_ns=int(stamp_s * 1e9), center=np.array(eye), **kwargs)


def test_obstacles_persist_out_of_view(room, integrate):
    core = MappingCore()
    for i in range(3):
        esdf = integrate(core, room, (6.3, 4.3, 1.5), 0.1 * i)
    hard_before, _, _, _ = esdf.query(PILLAR_FACE)
    assert hard_before[0] < 0.15
    for i in range(5):  # turn round: the pillar is behind the camera now
        esdf = integrate(core, room, (0.0, 4.3, 1.5), 0.5 + 0.1 * i)
    hard_after, _, _, _ = esdf.query(PILLAR_FACE)
    assert hard_after[0] < 0.15


def test_glass_persists_out_of_view(room, integrate):
    core = MappingCore()
    eye = (5.0, 7.5, 1.5)
    glass = np.array([[7.0, 7.5, 1.5]])
    for i in range(3):
        integrate(core, room, (7.5, 7.5, 1.5), 0.1 * i, eye=eye)
    for i in range(5):
        esdf = integrate(core, room, (2.0, 7.5, 1.5), 0.5 + 0.1 * i, eye=eye)
    assert esdf.query(glass)[0][0] <= 0.1
    depth_only = MappingCore()
    for i in range(3):
        esdf = integrate(depth_only, room, (7.5, 7.5, 1.5), 0.1 * i, reliability="none", eye=eye)
    assert esdf.query(glass)[0][0] > 0.5  # depth sees through the glass


def test_reliable_free_space_clears_and_unreliable_never_does(room, integrate):
    with_crate = BoxWorld([*room.boxes, CRATE])
    crate_face = np.array([[5.05, 4.3, 1.5]])  # the voxel holding the crate's -x face
    for reliability, clear_free_space, cleared in (
        (1.0, True, True),
        (0.5, True, False),  # soft: tau_h < M <= tau_s
        (0.0, True, False),  # hard: becomes a virtual obstacle anyway
        ("none", False, False),  # an unmatched frame adds obstacles only
        ("none", True, True),  # depth only: every pixel is trusted
    ):
        core = MappingCore()
        for i in range(3):
            integrate(core, with_crate, (6.3, 4.3, 1.5), 0.1 * i)
        assert hard_log_odds(core, crate_face)[0] > 0
        for i in range(8):  # 3 hits (2.55) need 7 misses (0.4 each) to go negative
            integrate(
                core,
                room,
                (6.3, 4.3, 1.5),
                0.5 + 0.1 * i,
                reliability,
                clear_free_space=clear_free_space,
            )
        assert (hard_log_odds(core, crate_face)[0] < 0) == cleared, (reliability, clear_free_space)


def test_unobserved_voxels_decay(room, integrate):
    # The pillar is 2 m from the camera: nothing is kept near the vehicle here.
    core = MappingCore(MappingConfig(decay_s=1.0, decay_keep_m=0.0))
    integrate(core, room, (6.3, 4.3, 1.5), 0.0)
    integrate(core, room, (0.0, 4.3, 1.5), 0.5)
    assert hard_log_odds(core, PILLAR_SURFACE)[0] > 0
    for t in np.arange(0.6, 1.6, 0.1):
        esdf = integrate(core, room, (0.0, 4.3, 1.5), t)
    assert hard_log_odds(core, PILLAR_SURFACE)[0] == 0
    assert esdf.query(PILLAR_FACE)[0][0] > 0.5
    i, j, k = np.floor((PILLAR_FACE[0] - esdf.origin) / esdf.resolution_m + 0.5).astype(int)
    assert not esdf.observed[i, j, k]


def test_what_lies_within_reach_of_the_vehicle_is_not_forgotten(room, integrate):
    # Seen once, then 2.5 s looking the other way: a pillar 2 m in front of the vehicle stays
    # while the vehicle is within decay_keep_m of it, and goes once the vehicle has left.
    core = MappingCore(MappingConfig(decay_s=1.0, decay_keep_m=2.5))
    integrate(core, room, (6.3, 4.3, 1.5), 0.0)
    for t in np.arange(0.5, 3.0, 0.1):
        integrate(core, room, (0.0, 4.3, 1.5), t)
    assert hard_log_odds(core, PILLAR_SURFACE)[0] > 0
    for t in np.arange(3.0, 4.5, 0.1):
        integrate(core, room, (0.0, 4.3, 1.5), t, eye=(2.0, 4.3, 1.5))
    assert hard_log_odds(core, PILLAR_SURFACE)[0] == 0


def test_world_grid_recentres_and_keeps_the_overlap(room, integrate):
    core = MappingCore(MappingConfig(world_extent_m=(10.0, 10.0, 4.0)))
    integrate(core, room, (6.3, 4.3, 1.5), 0.0)
    origin = core.map.origin_index.copy()
    far_eye = (8.5, 8.5, 1.5)  # its local grid sticks out of the first world window
    integrate(core, room, (9.0, 9.0, 1.5), 0.1, eye=far_eye)
    assert not np.array_equal(origin, core.map.origin_index)
    assert hard_log_odds(core, PILLAR_SURFACE)[0] > 0


def test_a_move_beyond_the_world_grid_starts_afresh(room, integrate):
    config = MappingConfig(world_extent_m=(8.0, 8.0, 4.0))
    core, fresh = MappingCore(config), MappingCore(config)
    integrate(core, room, (6.3, 4.3, 1.5), 0.0, eye=(1.0, 4.3, 1.5))
    far = {"target": (9.5, 1.0, 1.5), "eye": (9.5, 9.5, 1.5)}  # more than the grid away
    esdf = integrate(core, room, far["target"], 0.1, eye=far["eye"])
    integrate(fresh, room, far["target"], 0.1, eye=far["eye"])
    np.testing.assert_array_equal(core.map.origin_index, fresh.map.origin_index)
    np.testing.assert_array_equal(core.map.hard, fresh.map.hard)  # nothing old wrapped in
    assert esdf.observed.any()


def test_points_outside_the_grid_change_nothing():
    from trustnav_mapping.fusion import FusedMap
    from trustnav_mapping.observation import Observation

    config = MappingConfig(local_extent_m=(1.0, 1.0, 1.0), world_extent_m=(2.0, 2.0, 1.0))
    fused = FusedMap(config)
    fused.ensure_contains(np.zeros(3, np.int64), np.array([10, 10, 10]))
    lo = fused.origin_index * config.resolution_m
    hi = lo + np.array(config.world_extent_m)
    half = config.resolution_m / 2
    outside = np.array(
        [
            lo - (half, 0, 0),  # just below: truncation alone would round it into voxel 0
            lo - (0, 0, half),
            hi - np.array((0.0, half, half)),  # x on the far face: outside
            (np.nan, 0.0, 0.0),
            (np.inf, 0.0, 0.0),
            (1e12, 0.0, 0.0),
        ],
        dtype=np.float32,
    )
    assert np.all(fused.flat_index(outside) == -1)
    inside = np.array([lo + half, hi - half], dtype=np.float32)
    assert fused.flat_index(inside).tolist() == [0, fused.hard.size - 1]
    before = fused.cells.copy()
    empty = np.zeros((0, 3), np.float32)
    edge = outside[:3]  # what an observation can hold: finite points off the grid
    fused.integrate(Observation(np.zeros(3, np.float32), edge, edge, edge, edge, {}), 1.0)
    np.testing.assert_array_equal(fused.cells, before)
    fused.integrate(Observation(np.zeros(3, np.float32), inside, empty, empty, empty, {}), 2.0)
    assert np.count_nonzero(fused.hard) == 2 and not fused._evidence.any()


def _single_point_map() -> tuple[MappingConfig, FusedMap, np.ndarray, int]:
    config = MappingConfig()
    fused = FusedMap(config)
    point = np.array([[1.05, 1.05, 1.05]], dtype=np.float32)
    fused.ensure_contains(np.zeros(3, dtype=np.int64), np.array(config.local_shape))
    return config, fused, point, int(fused.flat_index(point)[0])


_EMPTY = np.zeros((0, 3), np.float32)


def _seen_free(point: np.ndarray) -> Observation:
    return Observation(np.zeros(3, np.float32), _EMPTY, _EMPTY, _EMPTY, point, {})


def _virtual(point: np.ndarray, is_guess: bool) -> Observation:
    flag = np.array([is_guess])
    return Observation(np.zeros(3, np.float32), _EMPTY, point, _EMPTY, _EMPTY, {}, flag, flag[:0])


def test_a_guess_leaves_space_seen_free_free():
    config, fused, point, cell = _single_point_map()
    for stamp in (1.0, 2.0):  # seen empty twice through reliable pixels
        fused.integrate(_seen_free(point), stamp)
    assert fused.hard.reshape(-1)[cell] == pytest.approx(-2 * config.log_odds_miss)
    fused.integrate(_virtual(point, is_guess=True), 3.0)
    assert fused.hard.reshape(-1)[cell] == pytest.approx(-2 * config.log_odds_miss)
    fused.integrate(
        _virtual(point, is_guess=False), 4.0
    )  # a slab about a seen plane still marks it
    assert fused.hard.reshape(-1)[cell] > -2 * config.log_odds_miss
    paper = FusedMap(MappingConfig(guess_free_below=None))
    paper.cells[:] = fused.cells
    paper.origin_index = fused.origin_index
    before = paper.hard.reshape(-1)[cell].copy()
    paper.integrate(_virtual(point, is_guess=True), 5.0)
    assert paper.hard.reshape(-1)[cell] > before


def test_one_look_at_free_space_clears_a_guess_but_not_a_slab():
    config, fused, point, cell = _single_point_map()
    fused.integrate(_virtual(point, is_guess=True), 1.0)
    assert fused.window(fused.origin_index, fused.shape)[0].reshape(-1)[cell]  # an obstacle
    fused.integrate(_seen_free(point), 2.0)
    assert fused.hard.reshape(-1)[cell] < config.occupied_above  # free again
    slab = FusedMap(config)
    slab.ensure_contains(np.zeros(3, dtype=np.int64), np.array(config.local_shape))
    slab.integrate(_virtual(point, is_guess=False), 1.0)
    slab.integrate(_seen_free(point), 2.0)
    assert slab.hard.reshape(-1)[cell] > config.occupied_above  # still an obstacle
    # A guess and a slab point in one voxel in one frame: the slab's evidence counts.
    both = FusedMap(config)
    both.ensure_contains(np.zeros(3, dtype=np.int64), np.array(config.local_shape))
    two = np.repeat(point, 2, axis=0)
    flags = np.array([True, False])
    both.integrate(
        Observation(np.zeros(3, np.float32), _EMPTY, two, _EMPTY, _EMPTY, {}, flags), 1.0
    )
    assert both.hard.reshape(-1)[cell] == pytest.approx(config.log_odds_hit * config.weight_virtual)
