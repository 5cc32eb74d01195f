"""The planner's pure core: (vehicle state, goal, ESDF, reliability map) -> Trajectory message.

No bus here: the service feeds it the newest inputs; every stale, missing, clipped or corrupted
input ends up in the trajectory's warnings with degraded=True, never silently used.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np
import torch

from trustnav_planner.checkpoint import PlannerCheckpoint
from trustnav_planner.costs import (
    CostTerms,
    EgoFrame,
    EsdfGrid,
    sanitize_layer,
    trajectory_costs,
    unreliability_cost,
)
from trustnav_planner.route import Route, height_first, route_subgoal
from trustnav_planner.sampler import Conditioning, CostInputs, GuidedSampler, SamplerConfig
from trustnav_schemas.concepts import TAU_SOFT
from trustnav_schemas.messages import EsdfMap, Goal, ReliabilityMap, Trajectory, VehicleState
from trustnav_schemas.vehicle import MAX_ACCEL_MPS2, MAX_SPEED_MPS

logger = logging.getLogger(__name__)

NAN_POLICIES = ("occupied", "refuse")


#: [m] around the vehicle, space a turn may cross unobserved (about the camera's near limit).
TURN_GRACE_M = 0.3
#: [m/s] a turn is offered only to a vehicle about at rest (holding, facing away from its goal):
#: from speed, the short move to rest overshoots along the velocity (once into a door's jamb).
TURN_MAX_SPEED_MPS = 0.3


class PlanningError(ValueError):
    """The inputs cannot give a safe plan (e.g. a corrupted ESDF under nan_policy='refuse')."""


@dataclass
class PlannerConfig:
    """Planning behaviour around the sampler."""

    sampler: SamplerConfig = field(default_factory=SamplerConfig)
    max_subgoal_m: float = 3.5  # a farther goal is replaced by the point this far along the way
    # That sub-goal makes the goal's height difference first and goes the remaining distance
    # horizontally (route.height_first), else it lies on the straight line to the goal.
    subgoal_height_first: bool = True
    stale_state_s: float = 0.5
    stale_esdf_s: float = 2.0
    stale_reliability_s: float = 1.0
    esdf_nan: str = "occupied"  # non-finite voxels: "occupied" (degraded plan) or "refuse" (error)
    warm_start: bool = True  # start from the previous plan for the same goal, shifted to now
    fast_replan: bool = True  # with a warm start, use the sampler's fast_steps
    max_outside_share: float = 0.25  # warn when more of the plan than this lies outside the map
    threads: int = 1  # torch intra-op threads; more only hurts at these tensor sizes on shared CPUs
    seed: int | None = None  # fixed sampling noise (tests, benchmarks); None: fresh each plan
    # Weight of the minimum-acceleration fit applied to the chosen plan before it is published
    # (0: publish the raw sample). Sampled waypoints carry residual denoising noise that second
    # differences amplify by 1/dt^2 into accelerations no vehicle flies; the fit keeps the shape.
    smoothing: float = 20.0
    # How strongly that fit holds each candidate's end point, relative to `smoothing` (0: free).
    # C_goal acts on the last waypoint only, so guidance leaves a kink there, and the free fit
    # took about half of it back. Val (ds2 / ds3 / ds4, 300 samples each, 2026-12-18), 0 -> 0.3:
    # goal 0.494 / 0.508 / 0.649 -> 0.407 / 0.442 / 0.569 m, violation 0.52 / 0.77 / 2.47 ->
    # 0.28 / 0.88 / 2.46 %, mean reliability 0.958 / 0.967 / 0.902 -> 0.951 / 0.966 / 0.885. At 1
    # (goal 0.394 / 0.439 / 0.555 m) the mirror_corridor demo took 59-144 s, at 0.3 37-51 s, at 0
    # 27-39 s (likely, not verified: plans ending where guidance put them reach into its doorway).
    smoothing_end: float = 0.3
    # Within this distance of the goal [m] a minimum-jerk approach that comes to rest on the goal
    # joins the K candidates, scored on the same costs (0: off). The denoiser learned from goals
    # 2-6 m away and overshoots a goal closer than that; the vehicle then circles it.
    terminal_approach_m: float = 1.5
    terminal_speed_mps: float = 0.6  # average speed of that approach
    # When the sub-goal lies more than this off the heading of a vehicle about at rest [deg]
    # (outside the camera's view: the denoiser learned goals ahead, and for one behind it samples
    # sideways into walls), a short move of turn_step_m towards it at the current altitude, at
    # terminal_speed_mps, through observed space only, joins the candidates, scored and checked
    # like them: the gateway yaws along the path, so the vehicle turns to face the goal. Without
    # it a vehicle that last moved away from the goal held there, facing away, until the flight's
    # timeout (mirror_corridor). Off by default (0): at 60 deg mirror_corridor reached its goal in
    # 3 of 5 runs with 67-157 m flown, against 3 of 4 with 27-46 m without it (the vehicle turned
    # back and forth in front of the blocked doorway instead of holding).
    turn_toward_goal_deg: float = 0.0
    turn_step_m: float = 0.6
    # Candidates that keep this much beyond the vehicle radius from hard obstacles [m] are
    # preferred to those that only just keep the radius (ESDF voxels and tracking are not exact).
    clearance_margin_m: float = 0.1
    # What the vehicle can fly (trustnav_schemas.vehicle, the gateway's limits too): candidates
    # beyond them are not chosen, since the gateway would refuse them.
    max_speed_mps: float = MAX_SPEED_MPS
    max_accel_mps2: float = MAX_ACCEL_MPS2
    # Where no candidate is both clear of hard obstacles and within the limits, the chosen one is
    # flown only along its stretch that is both, and brought to rest at that stretch's end at
    # stop_decel_mps2 or less (a receding-horizon plan must end in a state it can stay in). A
    # plan whose tail, 2-3 s ahead, runs into an obstacle is otherwise refused by the gateway as
    # a whole, and a vehicle with no plan to go on holds where it is until one passes.
    stop_short: bool = True
    stop_decel_mps2: float = 2.5
    # Sub-goals along a route around the hard layer's obstacles (route.py) instead of along the
    # straight line: a goal behind a wall or a glass partition is approached around it. Not the
    # paper's planner, so off here and in `eval planner` (on single-frame maps, whose virtual
    # obstacles hide most routes, it cost 0.3 m of goal distance on val); the service turns it on
    # for its time-fused map.
    route_subgoals: bool = False
    # Candidates with more than this share of their waypoints in voxels the map has never observed
    # (beyond unobserved_grace_m of the start, where the camera cannot see) rank below those
    # within it: unseen space may hide an obstacle the ESDF calls free. 1.0: no preference.
    max_unobserved_share: float = 0.25
    unobserved_grace_m: float = 0.6
    # When no candidate is within max_unobserved_share: those within this of the least share.
    unobserved_slack: float = 0.1
    # Added to each candidate's cost C when choosing (not guidance): w_safe * C_safe, the mean
    # of 1 - M over its waypoints in front of the camera that took the reliability map (the
    # training's L_safe, on the map given; needs the map's camera geometry), and w_unobserved *
    # its unobserved share (as above). Chosen on the val splits of ds2, ds3 and ds4 (300 samples
    # each, 2026-12-18): from 0 / 0 to 5 / 5, violation 0.69 / 0.88 / 2.74 % -> 0.52 / 0.77 /
    # 2.47 %, mean teacher reliability 0.934 / 0.941 / 0.876 -> 0.958 / 0.967 / 0.902, goal
    # 0.487 / 0.508 / 0.648 -> 0.494 / 0.508 / 0.649 m.
    w_safe: float = 5.0
    w_unobserved: float = 5.0
    # The flight's known bounds (a room's floor, walls and ceiling) [m], world frame: space
    # outside them joins the hard layer, within the local grid and beyond it, so a wall or a
    # ceiling the camera has not seen still repels the plan.
    # None: only the map's obstacles.
    geofence_min: tuple[float, float, float] | None = None
    geofence_max: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        if isinstance(self.sampler, dict):
            self.sampler = SamplerConfig(**self.sampler)
        for name in ("w_safe", "w_unobserved"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {value}")
        for name in (
            "max_subgoal_m",
            "stale_state_s",
            "stale_esdf_s",
            "stale_reliability_s",
            "stop_decel_mps2",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value}")
        if self.esdf_nan not in NAN_POLICIES:
            raise ValueError(f"esdf_nan must be one of {NAN_POLICIES}, got {self.esdf_nan!r}")
        if not 0.0 <= self.max_outside_share <= 1.0:
            raise ValueError(f"max_outside_share must be in [0, 1], got {self.max_outside_share}")
        if self.threads < 1:
            raise ValueError(f"threads must be >= 1, got {self.threads}")
        for name in ("smoothing", "smoothing_end"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {value}")
        if (self.geofence_min is None) != (self.geofence_max is None):
            raise ValueError("geofence_min and geofence_max must be given together")
        if self.geofence_min is not None:
            self.geofence_min = tuple(float(v) for v in self.geofence_min)
            self.geofence_max = tuple(float(v) for v in self.geofence_max)
            lo, hi = np.array(self.geofence_min), np.array(self.geofence_max)
            if (
                lo.shape != (3,)
                or hi.shape != (3,)
                or not (np.isfinite(lo).all() and (hi > lo).all())
            ):
                raise ValueError(
                    f"geofence must be two finite 3-vectors with min < max, got {self.geofence_min}, "
                    f"{self.geofence_max}"
                )
        if not 0.0 <= self.max_unobserved_share <= 1.0:
            raise ValueError(
                f"max_unobserved_share must be in [0, 1], got {self.max_unobserved_share}"
            )
        for name in (
            "terminal_approach_m",
            "clearance_margin_m",
            "unobserved_grace_m",
            "unobserved_slack",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {value}")
        if not (math.isfinite(self.turn_toward_goal_deg) and 0 <= self.turn_toward_goal_deg <= 180):
            raise ValueError(
                f"turn_toward_goal_deg must be in [0, 180], got {self.turn_toward_goal_deg}"
            )
        if not (math.isfinite(self.turn_step_m) and self.turn_step_m > 0):
            raise ValueError(f"turn_step_m must be finite and > 0, got {self.turn_step_m}")
        for name in ("max_speed_mps", "max_accel_mps2"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ValueError(f"{name} must be finite and > 0, got {getattr(self, name)}")
        if not (math.isfinite(self.terminal_speed_mps) and self.terminal_speed_mps > 0):
            raise ValueError(
                f"terminal_speed_mps must be finite and > 0, got {self.terminal_speed_mps}"
            )

    def to_dict(self) -> dict:
        return asdict(self)


def shift_plan(
    previous: Trajectory, now_ns: int, frame: EgoFrame, horizon: int, dt_s: float
) -> np.ndarray | None:
    """The previous plan resampled at now + i * dt (i < horizon) in the current ego frame, (H, 3);
    past its end the last waypoint is held. None when the plan is entirely in the past."""
    t_prev = (previous.stamp_ns - now_ns) * 1e-9 + np.arange(
        previous.waypoints.shape[0]
    ) * previous.dt_s
    if t_prev[-1] <= 0:
        return None
    t_new = np.arange(horizon) * dt_s
    world = np.stack(
        [np.interp(t_new, t_prev, previous.waypoints[:, a]) for a in range(3)], axis=-1
    )
    return frame.to_ego(world)


def smooth_trajectory(
    points: np.ndarray,
    start: np.ndarray,
    v0: np.ndarray,
    dt_s: float,
    weight: float,
    end_weight: float = 0.0,
) -> np.ndarray:
    """Minimum-acceleration fit of (..., H, 3) waypoints: argmin_p ||p - points||^2 +
    weight ||D2 p||^2, with p_0 pinned to the vehicle's ``start`` and p_1 - p_0 drawn to v0 * dt
    (the plan must start where and how the vehicle is), and p_H-1 drawn to the sample's end point
    with ``end_weight`` * weight (the fit smooths the way, it should not move where it ends). One
    linear solve of H unknowns for every trajectory and axis at once."""
    points = np.asarray(points, dtype=np.float64)
    h = points.shape[-2]
    second = np.zeros((h - 2, h))
    for i in range(h - 2):
        second[i, i : i + 3] = (1.0, -2.0, 1.0)
    lhs = np.eye(h) + weight * second.T @ second
    rhs = points.copy()
    # Start velocity: a weighted row (p_1 - p_0 = v0 dt), as strong as the smoothing.
    first = np.zeros(h)
    first[0], first[1] = -1.0, 1.0
    lhs += weight * np.outer(first, first)
    rhs += weight * np.outer(first, np.asarray(v0, dtype=np.float64) * dt_s)
    lhs[-1, -1] += end_weight * weight
    rhs[..., -1, :] += end_weight * weight * points[..., -1, :]
    lhs[0] = 0.0
    lhs[0, 0] = 1.0
    rhs[..., 0, :] = start
    lead = rhs.shape[:-2]
    columns = np.moveaxis(rhs.reshape(-1, h, 3), 1, 0).reshape(h, -1)  # (H, N * 3)
    solved = np.linalg.solve(lhs, columns).reshape(h, -1, 3)
    return np.moveaxis(solved, 0, 1).reshape(*lead, h, 3)


def within_limits(
    trajectories: np.ndarray, dt_s: float, max_speed_mps: float, max_accel_mps2: float
) -> np.ndarray:
    """bool (K,): which (K, H, 3) waypoint sequences keep every finite-difference speed and
    acceleration within the limits."""
    p = np.asarray(trajectories, dtype=np.float64)
    speed = np.linalg.norm(np.diff(p, axis=-2), axis=-1).max(axis=-1) / dt_s
    accel = np.linalg.norm(np.diff(p, 2, axis=-2), axis=-1).max(axis=-1) / dt_s**2
    return (speed <= max_speed_mps) & (accel <= max_accel_mps2)


def first_unsafe_waypoint(
    waypoints: np.ndarray,
    clearance: np.ndarray | None,
    dt_s: float,
    max_speed_mps: float,
    max_accel_mps2: float,
) -> int | None:
    """The first waypoint index of (H, 3) ``waypoints`` that is not safe to fly to: inside the
    vehicle radius of a hard obstacle (``clearance`` (H,): hard distance minus the radius, None:
    no layer) or reached over the speed limit or through the acceleration limit. None: all are."""
    p = np.asarray(waypoints, dtype=np.float64)
    bad = np.zeros(len(p), dtype=bool)
    if clearance is not None:
        bad |= np.asarray(clearance) < 0
    speed = np.linalg.norm(np.diff(p, axis=0), axis=1) / dt_s
    bad[1:] |= speed > max_speed_mps
    accel = np.linalg.norm(np.diff(p, 2, axis=0), axis=1) / dt_s**2
    bad[1:-1] |= accel > max_accel_mps2  # the second difference is centred on its waypoint
    hits = np.flatnonzero(bad)
    return int(hits[0]) if len(hits) else None


def stop_short(waypoints: np.ndarray, unsafe: int, dt_s: float, decel_mps2: float) -> np.ndarray:
    """(H, 3) waypoints at t = i dt that follow ``waypoints`` (H, 3) along their path and come to
    rest on waypoint ``unsafe - 1`` (the last one before the unsafe one), holding there: the
    original timing until the latest moment a constant deceleration of at most ``decel_mps2``
    still stops there, then that deceleration (from the start, harder, when even that is late)."""
    p = np.asarray(waypoints, dtype=np.float64)
    h = len(p)
    prefix = p[:unsafe]
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(prefix, axis=0), axis=1))])
    s_stop = float(arc[-1])
    if s_stop <= 1e-9:
        return np.repeat(p[:1], h, axis=0)
    speed = np.diff(arc) / dt_s  # over each interval of the prefix
    # The latest waypoint j from which a deceleration within decel_mps2 stops by s_stop.
    j, decel = 0, None
    for k in range(len(speed)):
        room = s_stop - arc[k]
        if room <= 1e-9 or speed[k] ** 2 / (2 * room) > decel_mps2:
            break
        j, decel = k, max(speed[k] ** 2 / (2 * room), 1e-9)
    if decel is None:  # too fast already: stop as hard as it takes
        decel = max(speed[0] ** 2 / (2 * s_stop), 1e-9)
    v_j = float(speed[j])
    t = (np.arange(h) - j) * dt_s
    braking = arc[j] + np.where(t < v_j / decel, v_j * t - 0.5 * decel * t**2, v_j**2 / (2 * decel))
    s = np.where(np.arange(h) < j, np.concatenate([arc, np.full(h - len(arc), s_stop)]), braking)
    s = np.minimum(s, s_stop)
    return np.stack([np.interp(s, arc, prefix[:, a]) for a in range(3)], axis=-1)


def terminal_approach(
    start: np.ndarray, v0: np.ndarray, goal: np.ndarray, horizon: int, dt_s: float, speed_mps: float
) -> np.ndarray:
    """(H, 3) waypoints at t = i dt: a minimum-jerk (quintic) path from ``start`` at velocity ``v0``
    (zero acceleration) to rest on ``goal``, then holding there. Its duration is the distance at
    ``speed_mps``, at least 1 s and at most the horizon."""
    start, v0, goal = (np.asarray(v, dtype=np.float64) for v in (start, v0, goal))
    delta = goal - start
    duration = float(np.clip(np.linalg.norm(delta) / speed_mps, 1.0, (horizon - 1) * dt_s))
    tau = np.minimum(np.arange(horizon) * dt_s, duration)[:, None]
    a3 = (20 * delta - 12 * v0 * duration) / (2 * duration**3)
    a4 = (-30 * delta + 16 * v0 * duration) / (2 * duration**4)
    a5 = (12 * delta - 6 * v0 * duration) / (2 * duration**5)
    return start + v0 * tau + a3 * tau**3 + a4 * tau**4 + a5 * tau**5


@dataclass(frozen=True)
class Target:
    """Where the candidates are steered: goal_ego, the sub-goal in the ego frame [m] (3,);
    distance_m, the goal's own distance [m]; route, the route it was taken along (None: none)."""

    goal_ego: np.ndarray
    distance_m: float
    route: Route | None


@dataclass(frozen=True)
class Scores:
    """What choose_candidate weighs, per candidate (K,): total, the cost C plus w_unobserved x
    the unobserved share plus w_safe x C_safe; clearances, the least hard distance minus the
    radius [m] (None: no hard layer), waypoint_clearances the same per waypoint (K, H);
    flyable, within the vehicle's limits; seen, mostly in
    observed space (None: no map); unobserved, the unobserved share; safe, C_safe (None: not
    scored)."""

    total: np.ndarray
    clearances: np.ndarray | None
    waypoint_clearances: np.ndarray | None
    flyable: np.ndarray
    seen: np.ndarray | None
    unobserved: np.ndarray | None
    safe: np.ndarray | None


class Planner:
    """A loaded checkpoint plus its sampler; one per thread (the sampler's scheduler is stateful)."""

    def __init__(
        self, checkpoint: PlannerCheckpoint, config: PlannerConfig, planner_id: str = "planner"
    ) -> None:
        self.checkpoint = checkpoint
        self.config = config
        self.planner_id = planner_id
        self.model = checkpoint.model.eval()
        self.sampler = GuidedSampler(
            self.model, checkpoint.normalizer, checkpoint.schedule, config.sampler
        )
        torch.set_num_threads(config.threads)
        self._grids: tuple[EsdfMap, tuple | None, EsdfGrid, EsdfGrid, list[str]] | None = None
        self._observed: tuple[EsdfMap, np.ndarray] | None = None
        self._generator = torch.Generator()
        if config.seed is not None:
            self._generator.manual_seed(config.seed)
        else:
            self._generator.seed()

    def reset(self, seed: int | None = None) -> None:
        """Start afresh (a new flight): forget the grids built for the last map and restart the
        sampling noise from ``seed`` (None: fresh noise). The exported denoiser is kept."""
        self._grids = None
        self._observed = None
        if seed is not None:
            self._generator.manual_seed(seed)
        else:
            self._generator.seed()

    @property
    def horizon(self) -> int:
        return self.model.config.horizon

    @property
    def dt_s(self) -> float:
        return self.model.config.dt_s

    def plan(
        self,
        state: VehicleState,
        goal: Goal,
        esdf: EsdfMap | None,
        reliability: ReliabilityMap | None,
        now_ns: int | None = None,
        previous: Trajectory | None = None,
    ) -> Trajectory:
        """Plan from ``state`` towards ``goal``. ``previous``: the last plan, for a warm start.

        The steps: the inputs (their age, the map's grids once per map, the tokens), the sub-goal,
        the candidates (sampled, fitted, and the hand-made ones), their scores, the choice, and
        the chosen plan made safe to fly (stop_short) and published with every warning.

        Raises PlanningError only where no plan can be trusted (corrupted ESDF and esdf_nan='refuse')."""
        started = time.perf_counter()
        now_ns = time.time_ns() if now_ns is None else now_ns
        cfg = self.config
        warnings: list[str] = []
        inputs = {"state": state.stamp_ns, "goal": goal.stamp_ns}
        state_age_s = (now_ns - state.stamp_ns) * 1e-9
        if state_age_s > cfg.stale_state_s:
            warnings.append(f"vehicle state is {state_age_s:.2f} s old (> {cfg.stale_state_s} s)")
        frame = EgoFrame(state.pose.position, state.pose.yaw())
        target = self._target(state, goal, frame)
        cost_inputs, esdf_warnings = self._cost_inputs(esdf, frame, now_ns)
        warnings += esdf_warnings
        if esdf is not None:
            inputs["esdf"] = esdf.stamp_ns
        target = self._routed(target, state, goal, frame, cost_inputs)
        image_tokens, reliability_tokens, rel_warnings = self._tokens(reliability, now_ns)
        warnings += rel_warnings
        if reliability is not None:
            inputs["reliability"] = reliability.stamp_ns
        v0_ego = frame.rotate_to_ego(np.asarray(state.velocity, dtype=np.float64))
        cond = Conditioning(
            v0=torch.from_numpy(v0_ego.astype(np.float32)),
            goal=torch.from_numpy(target.goal_ego.astype(np.float32)),
            image_tokens=image_tokens,
            reliability_tokens=reliability_tokens,
        )
        candidates, costs = self._candidates(
            state, goal, frame, cond, cost_inputs, esdf, target, previous, now_ns
        )
        scores = self._scores(candidates, costs, cost_inputs, esdf, reliability, state, warnings)
        chosen = choose_candidate(
            scores.total, scores.clearances, cfg.clearance_margin_m, scores.flyable, scores.seen
        )
        waypoints = self._made_safe(candidates[chosen], chosen, scores, cost_inputs, warnings)
        terms = costs.row(chosen)
        terms.update(
            subgoal_distance_m=float(np.linalg.norm(target.goal_ego)),
            goal_distance_m=target.distance_m,
        )
        if target.route is not None:
            terms["route_m"] = target.route.length_m
        if scores.unobserved is not None:
            terms["unobserved_share"] = float(scores.unobserved[chosen])
        if scores.safe is not None:
            terms["safe"] = float(scores.safe[chosen])
        terms["score"] = float(scores.total[chosen])
        return Trajectory(
            stamp_ns=state.stamp_ns,
            planner=self.planner_id,
            goal_id=goal.goal_id,
            dt_s=self.dt_s,
            waypoints=waypoints,
            velocities=np.gradient(waypoints, self.dt_s, axis=0).astype(np.float32),
            candidates=candidates,
            candidate_costs=scores.total.astype(np.float32),
            chosen=chosen,
            cost_terms=terms,
            inputs=inputs,
            latency_ms=(time.perf_counter() - started) * 1e3,
            degraded=bool(warnings),
            warnings=warnings,
        )

    def _target(self, state: VehicleState, goal: Goal, frame: EgoFrame) -> Target:
        """The goal in the ego frame, a far one replaced by its sub-goal (max_subgoal_m)."""
        cfg = self.config
        goal_ego = np.asarray(frame.to_ego(np.asarray(goal.position, dtype=np.float64)))
        # Scaled norm: a goal at 1e300 m must still give a direction, not inf * 0.
        scale = float(np.abs(goal_ego).max())
        distance = scale * float(np.linalg.norm(goal_ego / scale)) if scale > 0 else 0.0
        if not math.isfinite(distance):
            raise PlanningError(f"goal {goal.position} is not a finite point in the ego frame")
        if distance > cfg.max_subgoal_m:
            if cfg.subgoal_height_first:  # ego z is world z
                goal_ego = height_first(goal_ego, cfg.max_subgoal_m)
            else:
                goal_ego = (goal_ego / scale) * (scale / distance) * cfg.max_subgoal_m
            # Not a degradation: the far goal is reached through successive sub-goals.
            logger.debug(
                "goal %.1f m away clipped to a sub-goal at %.1f m", distance, cfg.max_subgoal_m
            )
        return Target(goal_ego, distance, None)

    def _routed(
        self,
        target: Target,
        state: VehicleState,
        goal: Goal,
        frame: EgoFrame,
        cost_inputs: CostInputs,
    ) -> Target:
        """``target`` with its sub-goal taken along a route around the hard layer's obstacles
        where the straight way is blocked (route_subgoals; route.py)."""
        cfg = self.config
        if not cfg.route_subgoals or cost_inputs.hard is None:
            return target
        hard = cost_inputs.hard
        route = route_subgoal(
            hard.bounded_distance(),
            hard.origin,
            hard.resolution_m,
            np.asarray(state.pose.position, dtype=np.float64),
            np.asarray(goal.position, dtype=np.float64),
            cfg.sampler.costs.radius_m,
            min(cfg.max_subgoal_m, target.distance_m),
            height_first_subgoal=cfg.subgoal_height_first,
        )
        if route is None:
            return target
        goal_ego = np.asarray(frame.to_ego(route.subgoal)) if route.detour else target.goal_ego
        return Target(goal_ego, target.distance_m, route)

    def _candidates(
        self,
        state: VehicleState,
        goal: Goal,
        frame: EgoFrame,
        cond: Conditioning,
        cost_inputs: CostInputs,
        esdf: EsdfMap | None,
        target: Target,
        previous: Trajectory | None,
        now_ns: int,
    ) -> tuple[np.ndarray, CostTerms]:
        """(K, H, 3) world candidates and their cost terms: the sampler's (warm-started from
        ``previous`` for the same goal), each fitted (smoothing), then the hand-made ones."""
        cfg = self.config
        warm = None
        if cfg.warm_start and previous is not None and previous.goal_id == goal.goal_id:
            shifted = shift_plan(previous, now_ns, frame, self.horizon, self.dt_s)
            if shifted is not None and np.isfinite(shifted).all():
                warm = torch.from_numpy(shifted.astype(np.float32))
        result = self.sampler.sample(
            cond,
            cost_inputs,
            fast=warm is not None and cfg.fast_replan,
            warm_start=warm,
            generator=self._generator,
        )
        candidates_ego = result.candidates.numpy().astype(np.float64)
        if not np.isfinite(candidates_ego).all():
            raise PlanningError("the sampler produced non-finite waypoints (corrupted checkpoint?)")
        candidates = frame.to_world(candidates_ego).astype(np.float32)
        start_position = np.asarray(state.pose.position, dtype=np.float64)
        start_velocity = np.asarray(state.velocity, dtype=np.float64)
        if cfg.smoothing > 0:
            # Every candidate is fitted and then judged as fitted (clearance, limits): a raw
            # sample is never flyable, and a fit that cuts a corner is caught by its clearance.
            candidates = smooth_trajectory(
                candidates,
                start_position,
                start_velocity,
                self.dt_s,
                cfg.smoothing,
                cfg.smoothing_end,
            ).astype(np.float32)
        costs = result.costs
        for approach in self._hand_made(state, goal, frame, esdf, target):
            approach_ego = torch.from_numpy(frame.to_ego(approach).astype(np.float32))[None]
            approach_costs = trajectory_costs(
                approach_ego,
                cond.goal,
                frame,
                cfg.sampler.costs,
                cost_inputs.hard,
                cost_inputs.soft,
            )
            candidates = np.concatenate([candidates, approach[None].astype(np.float32)])
            costs = CostTerms(
                *(
                    torch.cat([getattr(costs, n), getattr(approach_costs, n)])
                    for n in ("obs", "goal", "perc", "total")
                )
            )
        return candidates, costs

    def _hand_made(
        self,
        state: VehicleState,
        goal: Goal,
        frame: EgoFrame,
        esdf: EsdfMap | None,
        target: Target,
    ) -> list[np.ndarray]:
        """(H, 3) world candidates the denoiser does not sample well, judged like the sampled
        ones: the terminal approach near the goal, and the turn towards a goal behind the camera."""
        cfg = self.config
        start_position = np.asarray(state.pose.position, dtype=np.float64)
        start_velocity = np.asarray(state.velocity, dtype=np.float64)
        goal_ego = target.goal_ego
        extra: list[tuple[np.ndarray, bool]] = []  # (target, is a turn)
        if 0 < target.distance_m <= cfg.terminal_approach_m:
            extra.append((np.asarray(goal.position, dtype=np.float64), False))
        bearing = math.degrees(math.atan2(abs(goal_ego[1]), goal_ego[0]))
        hovering = float(np.linalg.norm(start_velocity)) < TURN_MAX_SPEED_MPS
        if cfg.turn_toward_goal_deg > 0 and bearing > cfg.turn_toward_goal_deg and hovering:
            heading = np.array([goal_ego[0], goal_ego[1], 0.0]) / math.hypot(*goal_ego[:2])
            extra.append((np.asarray(frame.to_world(heading * cfg.turn_step_m)), True))
        approaches = []
        for end, turning in extra:
            approach = terminal_approach(
                start_position,
                start_velocity,
                end,
                self.horizon,
                self.dt_s,
                cfg.terminal_speed_mps,
            )
            if turning:
                # The camera is not looking where a turn goes: only through space the map has
                # observed, beyond the camera's own near limit (unobserved space is not free
                # beside a vehicle that cannot see it).
                unseen = self._unobserved_shares(
                    approach[None], esdf, start_position, grace_m=TURN_GRACE_M
                )
                if unseen is None or unseen[0] > 0:
                    continue
            approaches.append(approach)
        return approaches

    def _scores(
        self,
        candidates: np.ndarray,
        costs: CostTerms,
        cost_inputs: CostInputs,
        esdf: EsdfMap | None,
        reliability: ReliabilityMap | None,
        state: VehicleState,
        warnings: list[str],
    ) -> Scores:
        """What the choice weighs for each (K, H, 3) candidate (see Scores); a reliability map
        without camera geometry is reported in ``warnings``."""
        cfg = self.config
        start_position = np.asarray(state.pose.position, dtype=np.float64)
        waypoint_clearances = self._clearances(candidates, cost_inputs)
        clearances = None if waypoint_clearances is None else waypoint_clearances.min(axis=-1)
        flyable = within_limits(candidates, self.dt_s, cfg.max_speed_mps, cfg.max_accel_mps2)
        unobserved = self._unobserved_shares(candidates, esdf, start_position)
        seen = None
        total = costs.total.numpy().astype(np.float64)
        if unobserved is not None:
            # Where every candidate runs into unseen space, those that run least into it.
            limit = max(cfg.max_unobserved_share, float(unobserved.min()) + cfg.unobserved_slack)
            seen = unobserved <= limit
            total = total + cfg.w_unobserved * unobserved
        safe = None
        if cfg.w_safe > 0 and reliability is not None:
            if reliability.intrinsics is None:
                warnings.append(
                    "reliability map carries no camera geometry: candidates not scored on it"
                )
            else:
                safe = unreliability_cost(
                    candidates,
                    reliability.as_float(),
                    reliability.intrinsics.focal_centre(),
                    reliability.T_world_camera.matrix(),
                )
                total = total + cfg.w_safe * safe
        return Scores(total, clearances, waypoint_clearances, flyable, seen, unobserved, safe)

    def _made_safe(
        self,
        waypoints: np.ndarray,
        chosen: int,
        scores: Scores,
        cost_inputs: CostInputs,
        warnings: list[str],
    ) -> np.ndarray:
        """The chosen (H, 3) candidate as it is published: stopped short of its first unsafe
        waypoint where it is not clear and flyable (stop_short), every remaining safety finding
        reported in ``warnings``."""
        cfg = self.config
        clearance = None if scores.clearances is None else scores.clearances[chosen]
        flyable = bool(scores.flyable[chosen])
        unsafe = None
        if cfg.stop_short and not (flyable and (clearance is None or clearance >= 0)):
            unsafe = first_unsafe_waypoint(
                waypoints,
                None if scores.waypoint_clearances is None else scores.waypoint_clearances[chosen],
                self.dt_s,
                cfg.max_speed_mps,
                cfg.max_accel_mps2,
            )
        if unsafe is not None and unsafe >= 2:
            waypoints = stop_short(waypoints, unsafe, self.dt_s, cfg.stop_decel_mps2).astype(
                np.float32
            )
            warnings.append(
                f"no candidate is clear and within the limits: the chosen one stops short at "
                f"waypoint {unsafe - 1} of {len(waypoints)}"
            )
            flyable = bool(
                within_limits(waypoints[None], self.dt_s, cfg.max_speed_mps, cfg.max_accel_mps2)[0]
            )
            clearances = self._clearances(waypoints, cost_inputs)
            clearance = None if clearances is None else float(clearances.min())
        if not flyable:
            warnings.append(
                f"no candidate keeps within {cfg.max_speed_mps} m/s and {cfg.max_accel_mps2} m/s^2: "
                "the gateway will refuse this plan"
            )
        warnings += self._safety_warnings(waypoints, clearance, cost_inputs)
        return waypoints

    def _cost_inputs(
        self, esdf: EsdfMap | None, frame: EgoFrame, now_ns: int
    ) -> tuple[CostInputs, list[str]]:
        cfg = self.config
        if esdf is None:
            return CostInputs(frame=frame), [
                "no ESDF: planned without obstacle or perception costs"
            ]
        warnings = []
        age = (now_ns - esdf.stamp_ns) * 1e-9
        if age > cfg.stale_esdf_s:
            warnings.append(f"ESDF is {age:.2f} s old (> {cfg.stale_esdf_s} s)")
        # The service replans several times per map: build the torch grids once per map message.
        fence = None if cfg.geofence_min is None else (cfg.geofence_min, cfg.geofence_max)
        if self._grids is None or self._grids[0] is not esdf or self._grids[1] != fence:
            layers, grid_warnings = {}, []
            for name in ("hard", "soft"):
                layer, n_bad = sanitize_layer(getattr(esdf, name), esdf.resolution_m)
                if n_bad:
                    if cfg.esdf_nan == "refuse":
                        raise PlanningError(
                            f"ESDF {name} layer has {n_bad} non-finite voxel(s); refusing to plan"
                        )
                    grid_warnings.append(
                        f"ESDF {name} layer: {n_bad} non-finite voxel(s) treated as occupied"
                    )
                layers[name] = EsdfGrid(
                    layer,
                    esdf.origin,
                    esdf.resolution_m,
                    esdf.truncation_m,
                    name=f"esdf.{name}",
                    # The geofence joins the hard layer, everywhere (beyond the local grid too).
                    bounds=fence if name == "hard" else None,
                )
            self._grids = (esdf, fence, layers["hard"], layers["soft"], grid_warnings)
        _, _, hard, soft, grid_warnings = self._grids
        return CostInputs(frame=frame, hard=hard, soft=soft), warnings + grid_warnings

    def _tokens(
        self, reliability: ReliabilityMap | None, now_ns: int
    ) -> tuple[torch.Tensor | None, torch.Tensor | None, list[str]]:
        """F_I and F_S for the model; neutral stand-ins (zero features, uniform doubtful map) with a
        warning when the map is missing or does not fit the model."""
        mc = self.model.config
        warnings = []
        image = rel = None
        if reliability is not None:
            age = (now_ns - reliability.stamp_ns) * 1e-9
            if age > self.config.stale_reliability_s:
                warnings.append(
                    f"reliability map is {age:.2f} s old (> {self.config.stale_reliability_s} s)"
                )
            image, rel = reliability.image_tokens, reliability.reliability_tokens
            expected_i, expected_s = (
                (mc.n_image_tokens, mc.image_token_dim),
                (mc.n_reliability_tokens, mc.reliability_token_dim),
            )
            if image.shape != expected_i or (mc.use_reliability and rel.shape != expected_s):
                warnings.append(
                    f"reliability map tokens F_I {image.shape} / F_S {rel.shape} do not fit the model's "
                    f"{expected_i} / {expected_s}: planned with neutral tokens"
                )
                image = rel = None
            elif not (np.isfinite(image).all() and np.isfinite(rel).all()):
                warnings.append(
                    "reliability map tokens are not finite: planned with neutral tokens"
                )
                image = rel = None
        else:
            warnings.append("no reliability map: planned with neutral image and reliability tokens")
        if image is None:
            image = np.zeros((mc.n_image_tokens, mc.image_token_dim), np.float32)
            # F_S of a uniform map at tau_s: "doubtful everywhere", neither trusted nor an obstacle.
            rel = np.full((mc.n_reliability_tokens, mc.reliability_token_dim), TAU_SOFT, np.float32)
        image_t = torch.from_numpy(np.asarray(image, dtype=np.float32)) if mc.use_image else None
        rel_t = torch.from_numpy(np.asarray(rel, dtype=np.float32)) if mc.use_reliability else None
        return image_t, rel_t, warnings

    def _clearances(self, points_world: np.ndarray, cost_inputs: CostInputs) -> np.ndarray | None:
        """Per waypoint of (..., H, 3) world trajectories: the hard-layer distance minus the
        vehicle radius [m], (..., H) (negative: the waypoint enters an obstacle's radius); None
        without a hard layer. A trajectory's clearance is its least waypoint's."""
        if cost_inputs.hard is None:
            return None
        distance = cost_inputs.hard.lookup(torch.from_numpy(np.asarray(points_world, np.float32)))
        return distance.numpy().astype(np.float64) - self.config.sampler.costs.radius_m

    def _unobserved_shares(
        self,
        points_world: np.ndarray,
        esdf: EsdfMap | None,
        start: np.ndarray,
        grace_m: float | None = None,
    ) -> np.ndarray | None:
        """Per trajectory (K, H, 3) world [m]: the share of its waypoints farther than
        ``grace_m`` (default unobserved_grace_m) from ``start`` whose voxel (or a face neighbour)
        the map has not observed; off the grid counts as unobserved. None without an ESDF."""
        if esdf is None:
            return None
        if self._observed is None or self._observed[0] is not esdf:
            from scipy.ndimage import binary_dilation

            # One voxel of slack: free-space rays sample each voxel of the frustum but the
            # trilinear ESDF a waypoint reads spans its neighbours too.
            self._observed = (esdf, binary_dilation(np.asarray(esdf.observed) > 0))
        observed = self._observed[1]
        p = np.asarray(points_world, dtype=np.float64)
        index = np.round((p - np.asarray(esdf.origin)) / esdf.resolution_m).astype(np.int64)
        inside = ((index >= 0) & (index < np.array(observed.shape))).all(axis=-1)
        clipped = np.clip(index, 0, np.array(observed.shape) - 1)
        seen = inside & observed[clipped[..., 0], clipped[..., 1], clipped[..., 2]]
        grace = self.config.unobserved_grace_m if grace_m is None else grace_m
        far = np.linalg.norm(p - start, axis=-1) > grace
        return (far & ~seen).mean(axis=-1)

    def _safety_warnings(
        self, waypoints_world: np.ndarray, clearance: float | None, cost_inputs: CostInputs
    ) -> list[str]:
        """Report (never hide) a published plan that enters an obstacle or leaves the known map.
        clearance: its least hard-layer distance minus the radius (_clearances), None: no layer."""
        warnings = []
        if clearance is None:
            return warnings
        if clearance < 0:
            warnings.append(
                f"chosen plan comes {-clearance:.2f} m inside the vehicle radius of a hard obstacle"
            )
        outside = cost_inputs.hard.outside_fraction(torch.from_numpy(waypoints_world))
        if outside > self.config.max_outside_share:
            warnings.append(
                f"{outside:.0%} of the plan lies outside the mapped volume (treated as free)"
            )
        return warnings


def choose_candidate(
    total_costs: np.ndarray,
    clearances: np.ndarray | None,
    margin_m: float = 0.0,
    flyable: np.ndarray | None = None,
    seen: np.ndarray | None = None,
) -> int:
    """The cheapest candidate of the first non-empty tier: flyable, in observed space and
    ``margin_m`` beyond the vehicle radius clear of every hard obstacle; the same with the radius
    clear; flyable and ``margin_m`` clear; flyable and the radius clear; the radius clear; else
    the cheapest overall (which the safety check reports as degraded). The cost alone can prefer
    a colliding candidate: a far goal's quadratic cost outweighs a few waypoints of CHOMP cost.
    flyable: bool (K,) within the vehicle's limits; seen: bool (K,) mostly in space the map has
    observed (None: all are)."""
    order = np.argsort(np.asarray(total_costs), kind="stable")
    n = len(order)
    clear = np.full(n, np.inf) if clearances is None else np.asarray(clearances)
    fly = np.ones(n, bool) if flyable is None else np.asarray(flyable, bool)
    known = np.ones(n, bool) if seen is None else np.asarray(seen, bool)
    tiers = (
        fly & known & (clear >= margin_m),
        fly & known & (clear >= 0),
        fly & (clear >= margin_m),
        fly & (clear >= 0),
        clear >= 0,
    )
    for tier in tiers:
        for k in order:
            if tier[k]:
                return int(k)
    return int(order[0])
