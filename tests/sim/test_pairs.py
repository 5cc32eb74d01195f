"""Start/goal pairs: every rule holds (altitude, true clearance, takeoff column, separation, an
expert path on the true map), the hazard crossings are right, most pairs cross a hazard, and the
sampling is deterministic."""

import logging
import math

import numpy as np
import pytest

from trustnav_sim.expert import ExpertConfig
from trustnav_sim.families import FAMILIES, generate_family_scene
from trustnav_sim.materials import Material
from trustnav_sim.pairs import (
    FlightPair,
    crossed_hazards,
    expert_reference,
    sample_pairs,
    trapezoid_time,
)
from trustnav_sim.scene import Box, Light, Scene
from trustnav_sim.truth import TrueDistanceField

COUNT = 3


@pytest.fixture(scope="module")
def family_pairs() -> dict[str, tuple[Scene, list[FlightPair]]]:
    out = {}
    for family in FAMILIES:
        scene = generate_family_scene(family, 4)
        out[family] = (scene, sample_pairs(scene, COUNT, 11))
    return out


def _room(boxes: list[Box], size=(12.0, 6.0, 3.5)) -> Scene:
    return Scene(
        name="pairs_room",
        bounds=((0.0, 0.0, 0.0), size),
        boxes=boxes,
        lights=[Light(position=(6.0, 3.0, size[2] - 0.3), intensity=5.0)],
    )


def _column_clearance(scene: Scene, p) -> float:
    """Distance of the takeoff column (0.3 m up to the start) from everything but the floor and
    what lies flat on it, measured independently of trustnav_sim.pairs."""
    lo, hi = scene.bounds_array
    lifted = Scene(
        name="column",
        bounds=((lo[0], lo[1], lo[2] - 5.0), tuple(hi)),
        boxes=[b for b in scene.boxes if b.center[2] + b.size[2] / 2 > lo[2] + 0.05],
        lights=[],
    )
    z = np.linspace(lo[2] + 0.3, p[2], 40)
    column = np.stack([np.full_like(z, p[0]), np.full_like(z, p[1]), z], axis=1)
    return float(TrueDistanceField(lifted, cell_m=1e3).distance(column).min())


def _dense_crossings(scene: Scene, a, b) -> set[str]:
    """Hazard materials whose footprint holds some point of the xy segment (2 mm steps)."""
    n = int(np.linalg.norm(np.subtract(b, a)[:2]) / 0.002) + 2
    t = np.linspace(0.0, 1.0, n)[:, None]
    xy = np.asarray(a)[None, :2] * (1 - t) + np.asarray(b)[None, :2] * t
    found = set()
    for box in scene.boxes:
        if box.material not in (Material.GLASS, Material.MIRROR, Material.GLOSSY, Material.EMITTER):
            continue
        c, s = math.cos(box.yaw), math.sin(box.yaw)
        d = xy - np.asarray(box.center[:2])
        u, v = c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]
        if np.any((np.abs(u) <= box.size[0] / 2) & (np.abs(v) <= box.size[1] / 2)):
            found.add(str(box.material))
    return found


@pytest.mark.parametrize("family", FAMILIES)
def test_family_pairs_keep_every_rule(family_pairs, family):
    scene, pairs = family_pairs[family]
    assert len(pairs) == COUNT
    truth = TrueDistanceField(scene, cell_m=1e3)  # one group: exact
    cfg = ExpertConfig()
    for pair in pairs:
        start, goal = np.asarray(pair.start), np.asarray(pair.goal)
        assert start[2] == pytest.approx(1.5) and goal[2] == pytest.approx(1.5)
        assert truth.distance(np.stack([start, goal])).min() >= 0.6
        assert _column_clearance(scene, pair.start) >= 0.4
        assert np.linalg.norm(goal - start) >= 6.0
        assert pair.crosses == tuple(sorted(set(pair.crosses)))
        assert set(pair.crosses) == _dense_crossings(scene, pair.start, pair.goal)
        # The expert's path exists, is no shorter than the straight line, and takes its time.
        assert pair.expert_length_m >= np.linalg.norm(goal - start) - 1e-3
        assert pair.expert_time_s == pytest.approx(
            trapezoid_time(pair.expert_length_m, cfg.cruise_speed_mps, cfg.max_accel_mps2),
            abs=2e-3,
        )
    reference = expert_reference(scene, pairs[0].start, pairs[0].goal)
    assert reference is not None
    assert reference[0] == pytest.approx(pairs[0].expert_length_m, abs=1e-3)


def test_most_pairs_cross_a_hazard(family_pairs):
    pairs = [p for _, ps in family_pairs.values() for p in ps]
    crossing = sum(bool(p.crosses) for p in pairs)
    assert crossing >= 0.75 * len(pairs), [(p.start, p.goal, p.crosses) for p in pairs]
    # A family built around glass crosses glass.
    for family in ("glass_office", "side_partition"):
        assert any("glass" in p.crosses for p in family_pairs[family][1]), family


def test_sampling_is_deterministic_and_extends():
    scene = generate_family_scene("side_partition", 2)
    first = sample_pairs(scene, 3, 5)
    assert sample_pairs(scene, 3, 5) == first
    assert sample_pairs(scene, 2, 5) == first[:2]  # a longer run extends a shorter one
    assert sample_pairs(scene, 2, 6) != first[:2]
    assert sample_pairs(scene, 0, 5) == []


def test_glass_wall_pairs_cross_it_and_the_expert_goes_round():
    """A glass partition across the room with a gap at one end: every straight line from one
    side to the other crosses glass, and the expert's way round is longer than the line."""
    wall = Box(center=(6.0, 2.35, 1.75), size=(0.05, 4.7, 3.5), material=Material.GLASS)
    scene = _room([wall])
    pairs = sample_pairs(scene, 2, 0)
    assert len(pairs) == 2
    for pair in pairs:
        assert pair.crosses == ("glass",)
        assert (pair.start[0] - 6.0) * (pair.goal[0] - 6.0) < 0  # opposite sides
        straight = math.dist(pair.start, pair.goal)
        assert pair.expert_length_m > straight + 0.3
    assert expert_reference(scene, (3.0, 2.0, 1.5), (9.0, 2.0, 1.5))[0] > 6.3


def test_no_takeoff_under_a_bench_and_glossy_floors_do_not_block():
    """A deck at 0.6 m over the west half (the start above it is clear, its column is not) and a
    glossy floor over the east half (flat on the floor: no obstacle to a takeoff)."""
    deck = Box(center=(3.0, 3.0, 0.6), size=(6.0, 6.0, 0.05), material=Material.DIFFUSE)
    gloss = Box(center=(9.0, 3.0, 0.005), size=(6.0, 6.0, 0.01), material=Material.GLOSSY)
    scene = _room([deck, gloss])
    pairs = sample_pairs(scene, 4, 1, min_separation_m=4.0)
    assert len(pairs) == 4
    for pair in pairs:
        assert pair.start[0] > 6.0 + 0.4 - 1e-9
        assert "glossy" in pair.crosses


def test_low_room_lowers_the_altitude():
    scene = _room([], size=(12.0, 6.0, 1.9))
    pairs = sample_pairs(scene, 1, 0)
    assert len(pairs) == 1 and pairs[0].start[2] == pytest.approx(1.9 - 0.6)
    assert pairs[0].crosses == ()


def test_fewer_pairs_when_the_room_is_too_small(caplog):
    scene = _room([], size=(5.0, 5.0, 3.0))
    with caplog.at_level(logging.WARNING, logger="trustnav_sim.pairs"):
        assert sample_pairs(scene, 2, 0, max_tries=50) == []
    assert "only 0 of 2 flight pairs" in caplog.text


def test_unreachable_goal_has_no_reference():
    # A closed glass box around the goal.
    walls = [
        Box(center=(9.0, 1.8, 1.75), size=(2.4, 0.05, 3.5), material=Material.GLASS),
        Box(center=(9.0, 4.2, 1.75), size=(2.4, 0.05, 3.5), material=Material.GLASS),
        Box(center=(7.8, 3.0, 1.75), size=(0.05, 2.4, 3.5), material=Material.GLASS),
        Box(center=(10.2, 3.0, 1.75), size=(0.05, 2.4, 3.5), material=Material.GLASS),
    ]
    scene = _room(walls)
    assert expert_reference(scene, (2.0, 3.0, 1.5), (9.0, 3.0, 1.5)) is None
    assert crossed_hazards(scene, (2.0, 3.0, 1.5), (9.0, 3.0, 1.5)) == ("glass",)


def test_trapezoid_time():
    assert trapezoid_time(15.0, 1.5, 1.5) == pytest.approx(15.0 / 1.5 + 1.0)
    assert trapezoid_time(1.0, 1.5, 1.5) == pytest.approx(2 * math.sqrt(1.0 / 1.5))
    # Continuous where the cruise speed is just reached.
    assert trapezoid_time(1.5, 1.5, 1.5) == pytest.approx(2 * math.sqrt(1.5 / 1.5))
