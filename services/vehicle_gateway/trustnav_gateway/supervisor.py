"""The safety supervisor: decides, every setpoint cycle, whether a plan is flown or the vehicle holds.

Pure (plans, maps, vehicle snapshots and times in; decisions and SafetyEvents out), so every rule
is tested without a link or a bus. The rules are written down in the package README.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from trustnav_gateway.occupancy import OccupancyGrid, first_occupied, segment_points
from trustnav_gateway.setpoints import Plan, Sample, flown_path, sample, stopping_point
from trustnav_schemas.messages import EsdfMap, SafetyEvent
from trustnav_schemas.vehicle import MAX_ACCEL_MPS2, MAX_SPEED_MPS

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class SupervisorConfig:
    """Limits the supervisor enforces (SI units, world ENU).

    stale_after_s: a plan whose first waypoint is older than this is not flown (brake and hold).
    future_tolerance_s: a plan stamped further in the future than this is refused (clock trouble).
    max_jump_m: the plan, sampled now, must be this close to the vehicle.
    max_speed_mps / max_accel_mps2: limits on the plan's velocity and acceleration profile
        (defaults: trustnav_schemas.vehicle, which the planner chooses within).
    max_tracking_error_m: while tracking, a larger gap to the setpoint stops the plan and holds.
    geofence_min / geofence_max: corners of the allowed box [m]; every waypoint must lie inside.
    brake_decel_mps2: deceleration assumed for the stopping point the hold flies to (2.5 stops the
        simulated vehicle from 1 m/s in 0.5 s without flying back; tune it per airframe).
    link_recovery_hold_s: after the link comes back the vehicle holds at least this long.
    max_state_age_s: a position estimate older than this (telemetry stopped while heartbeats
        have not yet timed out) is not flown on: brake and hold.

    Occupancy (the mapping's ESDF, hard layer; see occupancy.py for what counts as occupied):
    occupancy_clearance_m: a path point is occupied at a hard distance at or below this [m]
        (0: inside an obstacle; the planner keeps the vehicle's radius itself).
    max_map_age_s: a map older than this is not used: the occupancy check is off (reported).
    escape_radius_m: an occupied stretch at the start of a path, within this of the vehicle, is
        let through so that a vehicle inside a (virtual) obstacle can fly out of it.
    require_map: refuse plans, and brake a flown one, while the occupancy check is off. Off by
        default: the gateway also flies without a mapping service (takeoff, the trust-check
        pattern, a mapping restart), and then reports itself degraded instead.

    Looking (rule 9): a vehicle held because plans run into an occupied voxel turns, in place,
    towards where they were blocked, so that its camera sees that place again. An obstacle the map
    keeps from an unreliable glance (glare, a reflection) is cleared only by looking at it through
    reliable pixels, and a held vehicle otherwise keeps facing wherever it last flew. Plans
    refused by the limits or the geofence turn it towards where they headed (their last waypoint):
    the planner plans badly for a sub-goal behind its camera.
    look_when_blocked: turn the held vehicle so (off: the heading is kept, as in any other hold).
    look_sweep_deg / look_period_s: the heading sweeps this far either side of the blocked
        direction, once per period, so that the place is seen through other pixels too (a glare
        spot or a reflection moves across the image as the camera turns; 0: face it only).
    """

    stale_after_s: float = 0.5
    future_tolerance_s: float = 0.2
    max_jump_m: float = 1.0
    max_speed_mps: float = MAX_SPEED_MPS
    max_accel_mps2: float = MAX_ACCEL_MPS2
    max_tracking_error_m: float = 2.0
    geofence_min: tuple[float, float, float] = (-20.0, -20.0, 0.0)
    geofence_max: tuple[float, float, float] = (20.0, 20.0, 6.0)
    brake_decel_mps2: float = 2.5
    link_recovery_hold_s: float = 1.0
    max_state_age_s: float = 0.5
    occupancy_clearance_m: float = 0.0
    max_map_age_s: float = 2.0
    escape_radius_m: float = 0.2
    require_map: bool = False
    look_when_blocked: bool = True
    look_sweep_deg: float = 45.0
    look_period_s: float = 8.0

    def __post_init__(self) -> None:
        for name in (
            "stale_after_s",
            "future_tolerance_s",
            "max_jump_m",
            "max_speed_mps",
            "max_accel_mps2",
            "max_tracking_error_m",
            "brake_decel_mps2",
            "max_map_age_s",
            "look_period_s",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(
                    f"SupervisorConfig.{name} must be a finite number > 0, got {value!r}"
                )
        for name in (
            "link_recovery_hold_s",
            "occupancy_clearance_m",
            "escape_radius_m",
            "look_sweep_deg",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(
                    f"SupervisorConfig.{name} must be a finite number >= 0, got {value!r}"
                )
        low, high = np.asarray(self.geofence_min, float), np.asarray(self.geofence_max, float)
        if low.shape != (3,) or high.shape != (3,) or not np.all(np.isfinite(np.r_[low, high])):
            raise ValueError("SupervisorConfig.geofence_min/max must be finite (x, y, z) corners")
        if not np.all(low < high):
            raise ValueError(
                f"SupervisorConfig: geofence_min {self.geofence_min} must be below geofence_max "
                f"{self.geofence_max} on every axis"
            )


@dataclass(frozen=True)
class VehicleSnapshot:
    """What the supervisor needs to know about the vehicle now (world ENU).

    flying: in the air and not taking off or landing (only then are setpoints streamed).
    position_age_s: [s] since the position estimate was received.
    """

    position: np.ndarray
    velocity: np.ndarray
    connected: bool
    armed: bool
    mode: str
    flying: bool
    position_age_s: float = 0.0


@dataclass(frozen=True)
class Decision:
    """What to send this cycle: a tracking sample, a hold position, or nothing (idle / link lost).

    hold_yaw: the heading [rad, ENU] a hold turns to (rule 9), None: the heading is kept."""

    action: Literal["track", "hold", "none"]
    status: str
    sample: Sample | None = None
    hold_position: np.ndarray | None = None
    hold_yaw: float | None = None


def check_plan(
    plan: Plan, now_ns: int, position: np.ndarray | None, config: SupervisorConfig
) -> list[str]:
    """Every reason ``plan`` must not be flown, in words (empty: acceptable)."""
    reasons: list[str] = []
    points, speeds = plan.waypoints, plan.velocities
    if points.ndim != 2 or points.shape[1] != 3 or len(points) < 2:
        return [f"waypoints must be (H >= 2, 3), got {points.shape}"]
    if not (math.isfinite(plan.dt_s) and plan.dt_s > 0):
        return [f"dt_s must be finite and > 0, got {plan.dt_s}"]
    bad = ~np.isfinite(points).all(axis=1) | ~np.isfinite(speeds).all(axis=1)
    if bad.any():
        # Nothing else can be judged on a plan with holes in it.
        return [f"non-finite values (NaN/inf) at waypoints {np.flatnonzero(bad)[:5].tolist()}"]
    age_s = (now_ns - plan.stamp_ns) * 1e-9
    if age_s < -config.future_tolerance_s:
        reasons.append(f"stamped {-age_s:.2f} s in the future (clock skew?)")
    elif age_s > config.stale_after_s:
        reasons.append(f"already {age_s:.2f} s old on arrival (limit {config.stale_after_s} s)")
    low, high = np.asarray(config.geofence_min), np.asarray(config.geofence_max)
    outside = ((points < low) | (points > high)).any(axis=1)
    if outside.any():
        i = int(np.flatnonzero(outside)[0])
        reasons.append(
            f"waypoint {i} at {_fmt(points[i])} outside the geofence {_fmt(low)}..{_fmt(high)}"
            f" ({int(outside.sum())} waypoints outside)"
        )
    speed = np.linalg.norm(speeds, axis=1)
    if speed.max() > config.max_speed_mps:
        i = int(speed.argmax())
        reasons.append(
            f"speed {speed[i]:.2f} m/s at waypoint {i} over the {config.max_speed_mps} m/s limit"
        )
    accel = np.linalg.norm(plan.accelerations(), axis=1)
    if accel.max() > config.max_accel_mps2:
        i = int(accel.argmax())
        reasons.append(
            f"acceleration {accel[i]:.2f} m/s^2 at waypoint {i} over the "
            f"{config.max_accel_mps2} m/s^2 limit"
        )
    if position is not None:
        gap = float(np.linalg.norm(sample(plan, now_ns).position - position))
        if gap > config.max_jump_m:
            reasons.append(
                f"starts {gap:.2f} m from the vehicle (jump limit {config.max_jump_m} m)"
            )
    return reasons


def _fmt(v: np.ndarray) -> str:
    return "(" + ", ".join(f"{c:.2f}" for c in v) + ")"


@dataclass
class _Hold:
    position: np.ndarray
    reason: str


#: a held vehicle looks towards the blocked place while refusals keep coming this often [s]
LOOK_MEMORY_S = 1.0
#: closer than this horizontally [m] the direction to the blocked place is noise: no look
LOOK_MIN_DISTANCE_M = 0.3


@dataclass
class _Blocked:
    """Where refused plans ran into an occupied voxel, or where plans refused by the limits or
    the geofence headed (rule 9): the newest place, when the refusals began and when the newest
    came [ns]; looking: the held vehicle has begun to look."""

    position: np.ndarray
    since_ns: int
    last_ns: int
    looking: bool = False

    def current(self, now_ns: int) -> bool:
        """Whether refusals still come (the newest within LOOK_MEMORY_S)."""
        return (now_ns - self.last_ns) * 1e-9 <= LOOK_MEMORY_S


@dataclass
class Supervisor:
    """Owns the current plan and the hold; offer() plans as they arrive, step() every cycle.

    SafetyEvents accumulate in ``events`` until drained; ``counters`` counts every decision.
    Not thread-safe: the gateway calls it from its control loop only.
    """

    config: SupervisorConfig = field(default_factory=SupervisorConfig)
    events: list[SafetyEvent] = field(default_factory=list)
    counters: Counter = field(default_factory=Counter)
    _plan: Plan | None = None
    _hold: _Hold | None = None
    _commanded_hold: bool = False
    _link_was_lost: bool = False
    _link_ever_up: bool = False
    _recovery_hold_until_ns: int = 0
    _tracking: bool = False
    _hold_reason: str = "no plan"
    _state_stale: bool = False
    _grid: OccupancyGrid | None = None
    _occupancy: str = ""
    _blocked: _Blocked | None = None

    @property
    def plan(self) -> Plan | None:
        return self._plan

    @property
    def occupancy(self) -> str:
        """'on', or 'off: <why>': whether plans are being checked against the map."""
        return self._occupancy or "off: no map"

    def drain_events(self) -> list[SafetyEvent]:
        events, self.events = self.events, []
        return events

    def _event(
        self, now_ns: int, decision: str, reason: str, trajectory_stamp_ns: int | None = None
    ) -> None:
        self.counters[f"safety_{decision}"] += 1
        if decision == "accept":
            level = logging.DEBUG  # one per plan: the counters and events carry them
        elif decision in ("reject", "brake") or reason.startswith("link lost"):
            level = logging.WARNING
        else:
            level = logging.INFO
        logger.log(level, "supervisor %s: %s", decision, reason)
        self.events.append(
            SafetyEvent(
                stamp_ns=max(0, now_ns),
                decision=decision,
                reason=reason,
                trajectory_stamp_ns=trajectory_stamp_ns,
            )
        )

    # -- inputs ----------------------------------------------------------------------------

    def offer(self, plan: Plan, now_ns: int, vehicle: VehicleSnapshot | None) -> bool:
        """A new plan from the planner: accepted (it replaces the current one) or rejected."""
        if self._commanded_hold:
            # An operator's hold outranks the planner until they resume; not a safety finding.
            self.counters["plans_ignored_while_held"] += 1
            return False
        position = vehicle.position if vehicle is not None else None
        reasons = check_plan(plan, now_ns, position, self.config)
        if reasons:
            self.reject("; ".join(reasons), now_ns, plan.stamp_ns)
            finite = plan.waypoints[np.all(np.isfinite(plan.waypoints), axis=1)]
            if len(finite):
                # Where the planner meant to go: it plans badly for a sub-goal behind the camera
                # (trained with goals in view), and a held vehicle would keep facing away.
                self._note_blocked(finite[-1], now_ns)
            return False
        grid = self._usable_grid(now_ns)
        if grid is None:
            if self.config.require_map:
                reason = f"occupancy check {self.occupancy} and require_map is set"
                self.reject(reason, now_ns, plan.stamp_ns)
                return False
            checked = f"occupancy not checked ({self.occupancy})"
        else:
            hit = self._first_obstacle(plan, now_ns, position, grid)
            if hit is not None:
                self._refuse_occupied(plan, hit, now_ns, position, grid)
                return False
            checked = "clear of the map"
        self._plan = plan
        self._hold_reason = "no plan"
        self._blocked = None
        self._event(now_ns, "accept", f"within limits; {checked}", plan.stamp_ns)
        return True

    def offer_map(self, esdf: EsdfMap, now_ns: int, vehicle: VehicleSnapshot | None) -> None:
        """A new map from mapping: plans are checked against it from now on, and the plan being
        flown is checked again at once (an obstacle that appeared ahead stops it: brake, hold)."""
        self._grid = OccupancyGrid.from_map(esdf)
        grid = self._usable_grid(now_ns)
        if self._plan is None or grid is None:
            return
        position = vehicle.position if vehicle is not None else None
        where = self._enters_obstacle(self._plan, now_ns, position, grid)
        if where is None:
            return
        stamp = self._plan.stamp_ns
        reason = f"new map: the plan being flown {where}"
        self.counters["plans_stopped_occupied"] += 1
        self._plan, self._hold, self._tracking = None, None, False
        self._hold_reason = reason
        self._event(now_ns, "brake", reason, stamp)

    def reject(self, reason: str, now_ns: int, trajectory_stamp_ns: int | None = None) -> None:
        """Refuse a plan (from check_plan, or one that could not even be decoded) and hold."""
        self.counters["plans_rejected"] += 1
        self._event(now_ns, "reject", reason, trajectory_stamp_ns)
        self._plan = None
        self._tracking = False
        self._hold = None  # a new hold starts at the next step, from where the vehicle is then
        self._hold_reason = f"plan rejected: {reason}"

    def _note_blocked(self, point: np.ndarray, now_ns: int) -> None:
        """A refused plan was blocked at (or headed for) ``point`` (rule 9)."""
        blocked = self._blocked
        if blocked is None or not blocked.current(now_ns):
            self._blocked = _Blocked(np.array(point, dtype=np.float64), now_ns, now_ns)
        else:
            blocked.position, blocked.last_ns = np.array(point, dtype=np.float64), now_ns

    def _refuse_occupied(
        self,
        plan: Plan,
        hit: tuple[str, np.ndarray],
        now_ns: int,
        position: np.ndarray | None,
        grid: OccupancyGrid,
    ) -> None:
        """Refuse a plan through an occupied voxel (hit: where, in words and as a point); the
        previous plan goes on if it is still fresh and clear of the same map, else hold until a
        plan passes, looking towards the place (rule 9)."""
        self.counters["plans_refused_occupied"] += 1
        where, point = hit
        self._note_blocked(point, now_ns)
        previous = self._plan
        if previous is None:
            fallback = "no previous plan: holding"
        elif (now_ns - previous.stamp_ns) * 1e-9 > self.config.stale_after_s:
            fallback = "the previous plan is stale: holding"
        elif self._enters_obstacle(previous, now_ns, position, grid) is not None:
            fallback = "the previous plan enters an occupied voxel too: holding"
        else:
            self.counters["plans_rejected"] += 1
            self._event(now_ns, "reject", f"{where}; still flying the previous plan", plan.stamp_ns)
            return
        self.reject(f"{where}; {fallback}", now_ns, plan.stamp_ns)

    def _enters_obstacle(
        self, plan: Plan, now_ns: int, position: np.ndarray | None, grid: OccupancyGrid
    ) -> str | None:
        """Where the plan, from now on, enters an occupied voxel of ``grid``, in words; None: clear."""
        hit = self._first_obstacle(plan, now_ns, position, grid)
        return None if hit is None else hit[0]

    def _first_obstacle(
        self, plan: Plan, now_ns: int, position: np.ndarray | None, grid: OccupancyGrid
    ) -> tuple[str, np.ndarray] | None:
        """(in words, the point) where the plan, from now on, first enters an occupied voxel of
        ``grid``; None: clear.

        The path is the one sample() flies, every half voxel; the part already flown is skipped,
        and the vehicle may leave an obstacle it sits in (escape_radius_m, see occupancy.py)."""
        points, u = flown_path(plan, now_ns, grid.resolution_m / 2)
        hit = self._first_occupied(grid, points, position)
        if hit is None:
            return None
        where, i = float(u[hit.index]), int(u[hit.index])
        at = f"at waypoint {i}" if where == i else f"between waypoints {i} and {i + 1}"
        words = (
            f"enters an occupied voxel {at} {_fmt(hit.position)}: "
            f"{hit.describe_distance(self.config.occupancy_clearance_m)}"
        )
        return words, np.asarray(hit.position, dtype=np.float64)

    def _usable_grid(self, now_ns: int) -> OccupancyGrid | None:
        """The map to check against, or None while the occupancy check is off (no map, too old,
        stamped in the future); each change of that state is logged once and counted."""
        grid = self._grid
        if grid is None:
            state = "off: no map"
        else:
            age_s = (now_ns - grid.stamp_ns) * 1e-9
            if age_s > self.config.max_map_age_s:
                state = f"off: map older than {self.config.max_map_age_s} s"
            elif age_s < -self.config.future_tolerance_s:
                state = "off: map stamped in the future (clock skew?)"
            else:
                state = "on"
        if state != self._occupancy:
            if state == "on":
                logger.info("occupancy check on")
            else:
                self.counters["occupancy_check_off"] += 1
                logger.warning("occupancy check %s: plans are not checked against obstacles", state)
            self._occupancy = state
        return grid if state == "on" else None

    def command_hold(self, now_ns: int, reason: str = "commanded") -> None:
        """An operator's hold: latched until release_hold() (set_mode GUIDED or takeoff)."""
        self._commanded_hold = True
        self._plan = None
        self._tracking = False
        self._hold = None
        self._hold_reason = reason

    def release_hold(self) -> None:
        self._commanded_hold = False

    # -- the cycle -------------------------------------------------------------------------

    def step(self, now_ns: int, vehicle: VehicleSnapshot) -> Decision:
        """The decision for this cycle."""
        grid = self._usable_grid(now_ns)
        if not vehicle.connected and not self._link_ever_up:
            return Decision("none", "waiting for the vehicle's heartbeat")
        self._link_ever_up = True
        if not vehicle.connected:
            if not self._link_was_lost:
                self._link_was_lost = True
                self._event(now_ns, "hold", "link lost: nothing can be sent; hold when it returns")
            self._plan, self._hold, self._tracking = None, None, False
            return Decision("none", "link lost: will hold when it returns")
        if self._link_was_lost:
            self._link_was_lost = False
            self._recovery_hold_until_ns = now_ns + int(self.config.link_recovery_hold_s * 1e9)
            self._plan, self._hold, self._tracking = None, None, False
            self._hold_reason = "link recovered"
        if not vehicle.armed:
            return self._idle("idle: disarmed")
        if vehicle.mode != "GUIDED":
            return self._idle(f"idle: mode {vehicle.mode}")
        if not vehicle.flying:
            return self._idle("idle: on the ground, taking off or landing")

        if vehicle.position_age_s > self.config.max_state_age_s:
            return self._stale_state(now_ns, vehicle)
        self._state_stale = False
        if now_ns < self._recovery_hold_until_ns:
            return self._holding(now_ns, vehicle, "link recovered")
        if self._plan is None:
            return self._holding(now_ns, vehicle, self._hold_reason)
        age_s = (now_ns - self._plan.stamp_ns) * 1e-9
        if age_s > self.config.stale_after_s:
            stamp = self._plan.stamp_ns
            self._plan = None
            reason = f"stale plan: {age_s:.2f} s old (limit {self.config.stale_after_s} s)"
            self._hold, self._tracking = None, False
            self._event(now_ns, "brake", reason, stamp)
            return self._holding(now_ns, vehicle, reason, announce=False)
        if grid is None and self.config.require_map:
            stamp = self._plan.stamp_ns
            self._plan, self._hold, self._tracking = None, None, False
            reason = f"occupancy check {self.occupancy} and require_map is set"
            self._event(now_ns, "brake", reason, stamp)
            return self._holding(now_ns, vehicle, reason, announce=False)
        now_sample = sample(self._plan, now_ns)
        error = float(np.linalg.norm(now_sample.position - vehicle.position))
        if error > self.config.max_tracking_error_m:
            stamp = self._plan.stamp_ns
            self._plan, self._hold, self._tracking = None, None, False
            reason = f"tracking error {error:.2f} m over {self.config.max_tracking_error_m} m"
            self._event(now_ns, "brake", reason, stamp)
            return self._holding(now_ns, vehicle, reason, announce=False)
        if not self._tracking:
            self._tracking = True
            self._hold = None
            self._event(now_ns, "resume", "tracking a fresh plan", self._plan.stamp_ns)
        return Decision("track", "tracking", sample=now_sample)

    def _stale_state(self, now_ns: int, vehicle: VehicleSnapshot) -> Decision:
        """Telemetry stopped while heartbeats still count as alive: fly no plan on a stale state."""
        reason = f"position estimate older than {self.config.max_state_age_s} s"
        if not self._state_stale:
            self._state_stale = True
            stamp = self._plan.stamp_ns if self._plan is not None else None
            self._plan, self._hold, self._tracking = None, None, False
            self._event(now_ns, "brake", reason, stamp)
        return self._holding(now_ns, vehicle, reason, announce=False)

    def _brakes_into_obstacle(self, now_ns: int, position: np.ndarray, stop: np.ndarray) -> bool:
        grid = self._usable_grid(now_ns)
        if grid is None:
            return False
        line = segment_points(position, stop, grid.resolution_m / 2)
        return self._first_occupied(grid, line, position) is not None

    def _first_occupied(self, grid: OccupancyGrid, points: np.ndarray, position: np.ndarray | None):
        """first_occupied with this supervisor's clearance and escape rule (see occupancy.py)."""
        return first_occupied(
            grid,
            points,
            self.config.occupancy_clearance_m,
            escape_from=position,
            escape_radius_m=self.config.escape_radius_m,
        )

    def _idle(self, status: str) -> Decision:
        self._plan, self._hold, self._tracking = None, None, False
        self._blocked = None
        return Decision("none", status)

    def _look_yaw(self, now_ns: int, position: np.ndarray) -> float | None:
        """Rule 9: the heading [rad, ENU] a held vehicle turns to, towards where the refused plans
        were blocked and sweeping about it; None (keep the heading) when looking is off, the
        refusals stopped, or the place lies (about) straight above or below."""
        blocked = self._blocked
        if not self.config.look_when_blocked or self._commanded_hold:
            return None
        if blocked is None or not blocked.current(now_ns):
            return None
        dx, dy = (blocked.position - np.asarray(position, dtype=np.float64))[:2]
        if math.hypot(dx, dy) < LOOK_MIN_DISTANCE_M:
            return None
        if not blocked.looking:
            blocked.looking = True
            self.counters["looks_when_blocked"] += 1
            logger.info("holding: looking towards the blocked place %s", _fmt(blocked.position))
        phase = 2.0 * math.pi * (now_ns - blocked.since_ns) * 1e-9 / self.config.look_period_s
        sweep = math.radians(self.config.look_sweep_deg) * math.sin(phase)
        return math.atan2(dy, dx) + sweep

    def _holding(
        self, now_ns: int, vehicle: VehicleSnapshot, reason: str, announce: bool = True
    ) -> Decision:
        if self._hold is None:
            point = stopping_point(vehicle.position, vehicle.velocity, self.config.brake_decel_mps2)
            point = np.clip(point, self.config.geofence_min, self.config.geofence_max)
            if self._brakes_into_obstacle(now_ns, vehicle.position, point):
                # Stop harder than brake_decel_mps2 (the autopilot overshoots and comes back)
                # rather than aim the hold into an obstacle.
                point = np.clip(
                    vehicle.position, self.config.geofence_min, self.config.geofence_max
                )
                reason = f"{reason} (the stopping point is past an occupied voxel: holding here)"
            self._hold = _Hold(point, reason)
            self._tracking = False
            if announce:
                self._event(now_ns, "hold", f"{reason}: holding at {_fmt(point)}")
        status = "holding: commanded" if self._commanded_hold else f"holding: {self._hold.reason}"
        yaw = self._look_yaw(now_ns, vehicle.position)
        if yaw is not None:
            self.counters["hold_cycles_looking"] += 1
        return Decision("hold", status, hold_position=self._hold.position.copy(), hold_yaw=yaw)
