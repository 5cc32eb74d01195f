"""Start/goal pairs for closed-loop flights in any scene, with the expert's reference path.

A pair is two points at flight altitude with true clearance, far enough apart, connected for the
expert on the TRUE map (glass and mirrors solid), preferring pairs whose straight line crosses a
hazard (glass, a mirror, a glossy floor, an emitter), where perception is most likely to lie. The
expert's path length and time on the true map are the yardstick a flown path is compared with.

Speed: the expert plans on the whole room (its region margins are set to the room's diagonal, so
detours across the room are found in one search) at ExpertConfig's own resolution (0.15 m) in its
altitude band (0.3-3.0 m above the floor): 0.1-0.6 s per pair in the 12-22 m family rooms. Points
the expert could not connect (inside a room behind a closed glass door) are rejected before it
runs, from the connected free space of the same voxel grid."""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from trustnav_sim.expert import ExpertConfig, ExpertPlanner, ExpertTrajectory, box_grid_distance
from trustnav_sim.materials import Material
from trustnav_sim.scene import Scene
from trustnav_sim.truth import TrueDistanceField

logger = logging.getLogger(__name__)

#: Materials whose footprint a pair's straight line is checked against, in FlightPair.crosses.
HAZARD_MATERIALS: tuple[Material, ...] = (
    Material.EMITTER,
    Material.GLASS,
    Material.GLOSSY,
    Material.MIRROR,
)

#: Candidates drawn for one pair while none crosses a hazard; the first that crosses is taken.
CANDIDATES_PER_PAIR = 8

#: The takeoff column is checked from this height [m] above the floor up to the start.
COLUMN_FROM_M = 0.3
#: True clearance [m] the takeoff column needs (floor and floor-flat boxes aside).
COLUMN_CLEARANCE_M = 0.4
#: Boxes whose top is at most this high [m] above the floor (glossy zones) do not block a takeoff.
FLOOR_FLAT_M = 0.05


@dataclass(frozen=True)
class FlightPair:
    """One closed-loop flight: start and goal [m] world ENU at flight altitude (the vehicle takes
    off from (x, y, floor) below the start); ``crosses``: hazard materials whose box footprint the
    straight start->goal segment crosses in xy (sorted, unique); the expert's path on the true map
    and its time at the expert's trapezoidal speed profile."""

    start: tuple[float, float, float]
    goal: tuple[float, float, float]
    crosses: tuple[str, ...]
    expert_length_m: float
    expert_time_s: float


def trapezoid_time(length_m: float, cruise_mps: float, accel_mps2: float) -> float:
    """Time [s] to fly ``length_m`` from rest to rest, accelerating and braking at ``accel_mps2``
    and cruising at ``cruise_mps`` (a triangle profile when the path is too short to reach it)."""
    if length_m >= cruise_mps**2 / accel_mps2:
        return length_m / cruise_mps + cruise_mps / accel_mps2
    return 2.0 * math.sqrt(length_m / accel_mps2)


def expert_config(scene: Scene) -> ExpertConfig:
    """The expert used for references: ExpertConfig's defaults, searching the whole room at once,
    with a short flown horizon (only the planned path is used)."""
    lo, hi = scene.bounds_array
    diagonal = float(np.linalg.norm(hi - lo))
    return ExpertConfig(horizon=2, region_margin_m=diagonal, wide_region_margin_m=diagonal)


def expert_reference(scene: Scene, start, goal) -> tuple[float, float] | None:
    """(length_m, time_s) of the expert's path from ``start`` to ``goal`` [m] (3,) on the true
    map of ``scene``, no virtual obstacles; None when it finds no path."""
    planner = ExpertPlanner(TrueDistanceField(scene), expert_config(scene))
    return _reference(planner, np.asarray(start, float), np.asarray(goal, float))


def _reference(
    planner: ExpertPlanner, start: np.ndarray, goal: np.ndarray
) -> tuple[float, float] | None:
    delta = goal - start
    yaw = math.atan2(delta[1], delta[0])
    result = planner.plan(start, yaw, np.zeros(3), goal)
    if not isinstance(result, ExpertTrajectory):
        logger.debug("no expert path %s -> %s: %s", start, goal, result.detail)
        return None
    length = float(np.linalg.norm(np.diff(result.path, axis=0), axis=1).sum())
    cfg = planner.config
    return length, trapezoid_time(length, cfg.cruise_speed_mps, cfg.max_accel_mps2)


def crossed_hazards(scene: Scene, start, goal) -> tuple[str, ...]:
    """Hazard materials (sorted names) whose box footprint the xy segment start -> goal crosses."""
    return _Footprints(scene).crossed(np.asarray(start, float), np.asarray(goal, float))


class _Footprints:
    """The xy rectangles of a scene's hazard boxes, for segment crossing tests."""

    def __init__(self, scene: Scene) -> None:
        boxes = [b for b in scene.boxes if b.material in HAZARD_MATERIALS]
        self.materials = np.array([str(b.material) for b in boxes])
        self.center = np.array([b.center[:2] for b in boxes], float).reshape(-1, 2)
        self.half = np.array([b.size[:2] for b in boxes], float).reshape(-1, 2) / 2
        yaw = np.array([b.yaw for b in boxes], float)
        self.cos, self.sin = np.cos(yaw), np.sin(yaw)

    def crossed(self, a: np.ndarray, b: np.ndarray) -> tuple[str, ...]:
        if not len(self.materials):
            return ()

        def local(p: np.ndarray) -> np.ndarray:
            d = p[:2][None] - self.center
            return np.stack(
                [self.cos * d[:, 0] + self.sin * d[:, 1], -self.sin * d[:, 0] + self.cos * d[:, 1]],
                axis=1,
            )

        # Liang-Barsky clipping of the segment against each rectangle in its own frame.
        pa, pb = local(a), local(b)
        d = pb - pa
        t0, t1 = np.zeros(len(pa)), np.ones(len(pa))
        hit = np.ones(len(pa), bool)
        for k in range(2):
            parallel = np.abs(d[:, k]) < 1e-12
            hit &= ~(parallel & (np.abs(pa[:, k]) > self.half[:, k]))
            with np.errstate(divide="ignore", invalid="ignore"):
                ta = (-self.half[:, k] - pa[:, k]) / d[:, k]
                tb = (self.half[:, k] - pa[:, k]) / d[:, k]
            t0 = np.where(parallel, t0, np.maximum(t0, np.minimum(ta, tb)))
            t1 = np.where(parallel, t1, np.minimum(t1, np.maximum(ta, tb)))
        hit &= t0 <= t1
        return tuple(sorted(set(self.materials[hit].tolist())))


@dataclass
class _Candidate:
    start: np.ndarray
    goal: np.ndarray
    crosses: tuple[str, ...]


class _PairSampler:
    """Draws candidate pairs in one scene and checks every rule but the expert's."""

    def __init__(
        self,
        scene: Scene,
        altitude_m: float,
        clearance_m: float,
        min_separation_m: float,
        rng: np.random.Generator,
    ) -> None:
        self.scene, self.rng = scene, rng
        self.truth = TrueDistanceField(scene)
        self.planner = ExpertPlanner(self.truth, expert_config(scene))
        self.footprints = _Footprints(scene)
        self.clearance, self.separation = clearance_m, min_separation_m
        self.lo, self.hi = scene.bounds_array
        floor, ceiling = float(self.lo[2]), float(self.hi[2])
        self.z = floor + min(altitude_m, ceiling - floor - max(0.5, clearance_m))
        # The takeoff column ignores the floor and what lies flat on it: the room extends 1 m
        # further down, without the flat boxes.
        ground = Scene(
            name=scene.name,
            bounds=((*self.lo[:2], floor - 1.0), tuple(self.hi)),
            boxes=[b for b in scene.boxes if b.center[2] + b.size[2] / 2 > floor + FLOOR_FLAT_M],
            lights=[],
        )
        self.column_truth = TrueDistanceField(ground)
        top = max(self.z, floor + COLUMN_FROM_M)
        self.column = np.arange(floor + COLUMN_FROM_M, top + 1e-9, 0.1)
        self._components()

    def _components(self) -> None:
        """Label the expert's free voxels by 26-connected region, on the grid its whole-room
        search uses (room xy, its altitude band) with its blocking threshold."""
        cfg = self.planner.config
        floor = self.lo[2]
        self.origin = np.array([self.lo[0], self.lo[1], min(floor + cfg.min_altitude_m, self.z)])
        top = np.array(
            [self.hi[0], self.hi[1], max(min(floor + cfg.max_altitude_m, self.hi[2]), self.z)]
        )
        shape = tuple(int(n) for n in np.floor((top - self.origin) / cfg.resolution_m) + 1)
        limit = cfg.radius_m + cfg.margin_m
        clearance = box_grid_distance(self.scene, self.origin, cfg.resolution_m, shape, limit + 0.1)
        self.labels, _ = ndimage.label(clearance >= limit, structure=np.ones((3, 3, 3)))

    def _label(self, p: np.ndarray) -> int:
        idx = np.round((p - self.origin) / self.planner.config.resolution_m).astype(int)
        idx = np.clip(idx, 0, np.array(self.labels.shape) - 1)
        return int(self.labels[tuple(idx)])

    def _point(self) -> np.ndarray:
        xy = self.rng.uniform(self.lo[:2] + self.clearance, self.hi[:2] - self.clearance)
        return np.round(np.array([xy[0], xy[1], self.z]), 3)

    def _clear(self, p: np.ndarray) -> bool:
        return bool(self.truth.distance(p[None])[0] >= self.clearance)

    def _takeoff_clear(self, p: np.ndarray) -> bool:
        column = np.stack(
            [np.full_like(self.column, p[0]), np.full_like(self.column, p[1]), self.column], 1
        )
        return bool(self.column_truth.distance(column).min() >= COLUMN_CLEARANCE_M)

    def draw(self) -> _Candidate | None:
        """One try: a start and a goal; None when either breaks a rule."""
        start = self._point()
        if not (self._clear(start) and self._takeoff_clear(start)):
            return None
        goal = self._point()
        if np.linalg.norm(goal - start) < self.separation or not self._clear(goal):
            return None
        label = self._label(start)
        if label == 0 or label != self._label(goal):
            return None
        return _Candidate(start, goal, self.footprints.crossed(start, goal))


def sample_pairs(
    scene: Scene,
    count: int,
    seed: int,
    *,
    min_separation_m: float = 6.0,
    altitude_m: float = 1.5,
    clearance_m: float = 0.6,
    max_tries: int = 400,
) -> list[FlightPair]:
    """``count`` start/goal pairs in ``scene``, the same for the same (scene, count, seed); the
    first k pairs do not depend on ``count``.

    Start and goal lie ``altitude_m`` above the floor (lower where the ceiling is within
    max(0.5, clearance_m) of that), each with true clearance >= clearance_m, at least
    min_separation_m apart; the takeoff column below the start is clear by 0.4 m; the expert
    finds a path on the true map. Up to CANDIDATES_PER_PAIR candidates are drawn per pair and the
    first whose straight line crosses a hazard is preferred. ``max_tries``: candidate draws per
    pair; fewer pairs come back (with a warning) only when they run out."""
    if count < 0:
        raise ValueError(f"count must be >= 0, got {count}")
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    if count == 0:
        return []
    sampler = _PairSampler(
        scene, altitude_m, clearance_m, min_separation_m, np.random.default_rng(seed)
    )
    pairs: list[FlightPair] = []
    for _ in range(count):
        pair = _one_pair(sampler, max_tries)
        if pair is None:
            logger.warning(
                "%s: only %d of %d flight pairs after %d tries for the next one",
                scene.name,
                len(pairs),
                count,
                max_tries,
            )
            break
        pairs.append(pair)
    return pairs


def _one_pair(sampler: _PairSampler, max_tries: int) -> FlightPair | None:
    tries = 0
    while tries < max_tries:
        batch: list[_Candidate] = []
        while tries < max_tries and len(batch) < CANDIDATES_PER_PAIR:
            tries += 1
            candidate = sampler.draw()
            if candidate is None:
                continue
            batch.append(candidate)
            if candidate.crosses:
                break
        # A crossing candidate first, then the others in the order drawn.
        batch.sort(key=lambda c: not c.crosses)
        for candidate in batch:
            reference = _reference(sampler.planner, candidate.start, candidate.goal)
            if reference is not None:
                return FlightPair(
                    start=tuple(float(v) for v in candidate.start),
                    goal=tuple(float(v) for v in candidate.goal),
                    crosses=candidate.crosses,
                    expert_length_m=round(reference[0], 3),
                    expert_time_s=round(reference[1], 3),
                )
    return None
