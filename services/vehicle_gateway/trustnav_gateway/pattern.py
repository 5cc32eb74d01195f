"""Test patterns for a new vehicle: fly a line or a square through the gateway, then check the hold.

The pattern is published the way the planner publishes (receding-horizon Trajectory messages at
10 Hz), so the check exercises the same path as real flight: bus, supervisor, setpoints, autopilot.
"""

from __future__ import annotations

import itertools
import logging
import math
import threading
import time
from dataclasses import dataclass

import numpy as np

from trustnav_schemas import codec, keys
from trustnav_schemas.messages import SafetyEvent, Trajectory, VehicleState

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class Segment:
    """A straight move from start to end [m] (3,) with a trapezoidal speed profile, at rest at both
    ends: accelerate at accel_mps2 to speed_mps (or less on short segments), cruise, decelerate."""

    start: np.ndarray
    end: np.ndarray
    speed_mps: float
    accel_mps2: float

    @property
    def length(self) -> float:
        return float(np.linalg.norm(self.end - self.start))

    def _profile(self) -> tuple[float, float, float]:
        """(peak speed, ramp time, total time) of the trapezoid."""
        ramp_distance = self.speed_mps**2 / self.accel_mps2
        peak = (
            self.speed_mps
            if ramp_distance <= self.length
            else math.sqrt(self.length * self.accel_mps2)
        )
        ramp = peak / self.accel_mps2
        cruise = max(0.0, (self.length - peak * ramp) / peak) if peak > 0 else 0.0
        return peak, ramp, 2 * ramp + cruise

    @property
    def duration_s(self) -> float:
        return self._profile()[2]

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Position [m] and velocity [m/s] (3,) at t [s] after the segment starts (clamped)."""
        peak, ramp, total = self._profile()
        t = min(max(t, 0.0), total)
        a = self.accel_mps2
        if t < ramp:
            s, v = 0.5 * a * t * t, a * t
        elif t <= total - ramp:
            s, v = 0.5 * a * ramp * ramp + peak * (t - ramp), peak
        else:
            left = total - t
            s, v = self.length - 0.5 * a * left * left, a * left
        direction = (self.end - self.start) / self.length if self.length > 0 else np.zeros(3)
        return self.start + s * direction, v * direction


class Pattern:
    """A sequence of segments flown back to back; position/velocity as functions of time."""

    def __init__(self, segments: list[Segment]) -> None:
        self.segments = segments
        self.starts = np.cumsum([0.0] + [s.duration_s for s in segments])

    @property
    def duration_s(self) -> float:
        return float(self.starts[-1])

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        i = int(
            np.clip(np.searchsorted(self.starts, t, side="right") - 1, 0, len(self.segments) - 1)
        )
        return self.segments[i].at(t - self.starts[i])


def build_pattern(
    kind: str,
    origin: np.ndarray,
    yaw: float,
    size_m: float,
    speed_mps: float,
    accel_mps2: float = 1.5,
) -> tuple[Pattern, float]:
    """The pattern from ``origin`` [m] along heading ``yaw`` [rad, ENU] and the time [s] at which
    publishing stops: halfway along a last run-out leg, at speed, so the hold after the plans stop
    is a real brake and not a vehicle already at rest.

    line: out ``size_m`` along the heading and back. square: a counter-clockwise square of side
    ``size_m`` starting along the heading, back to the origin. Both stop at every corner.
    """
    if kind not in ("line", "square"):
        raise ValueError(f"unknown pattern {kind!r}: use 'line' or 'square'")
    if not (size_m > 0 and speed_mps > 0 and accel_mps2 > 0):
        raise ValueError("pattern size, speed and acceleration must be > 0")
    forward = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    left = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
    o = np.asarray(origin, dtype=float)
    if kind == "line":
        corners = [o, o + size_m * forward, o]
    else:
        corners = [o, o + size_m * forward, o + size_m * (forward + left), o + size_m * left, o]
    corners.append(o + size_m * forward)  # the run-out leg
    segments = [Segment(a, b, speed_mps, accel_mps2) for a, b in itertools.pairwise(corners)]
    pattern = Pattern(segments)
    stop_at = float(pattern.starts[-2] + segments[-1].duration_s / 2)
    return pattern, stop_at


def horizon_trajectory(
    pattern: Pattern,
    t: float,
    stamp_ns: int,
    goal_id: int,
    horizon_s: float = 2.0,
    dt_s: float = 0.1,
) -> Trajectory:
    """The pattern from t to t + horizon_s as a planner-style Trajectory stamped ``stamp_ns``."""
    times = t + dt_s * np.arange(round(horizon_s / dt_s) + 1)
    points, speeds = zip(*(pattern.at(float(x)) for x in times), strict=True)
    waypoints = np.asarray(points, dtype=np.float32)
    return Trajectory(
        stamp_ns=stamp_ns,
        planner="pattern",
        goal_id=goal_id,
        dt_s=dt_s,
        waypoints=waypoints,
        velocities=np.asarray(speeds, dtype=np.float32),
        candidates=waypoints[None],
        candidate_costs=np.zeros(1, dtype=np.float32),
    )


def probe_trajectories(position: np.ndarray, yaw: float, stamp_ns: int) -> dict[str, Trajectory]:
    """Plans the supervisor must refuse: one through the geofence (1 km away, so it is also far
    over any speed limit and can never be flown, whatever the fence), and one with NaN waypoints
    (built without validation: the contract itself forbids them)."""
    forward = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    steps = np.linspace(0.0, 1.0, 21)[:, None]
    through_fence = (position + 1000.0 * steps * forward).astype(np.float32)
    nan_plan = np.repeat(position[None].astype(np.float32), 21, axis=0)
    nan_plan[5:, 2] = np.nan
    fields = dict(
        planner="probe",
        goal_id=0,
        dt_s=0.1,
        velocities=None,
        candidates=None,
        candidate_costs=None,
        chosen=0,
        cost_terms={},
        inputs={},
        latency_ms=0.0,
        degraded=False,
        warnings=[],
    )
    return {
        "geofence": Trajectory(stamp_ns=stamp_ns, waypoints=through_fence, **fields),
        "nan": Trajectory.model_construct(stamp_ns=stamp_ns, waypoints=nan_plan, **fields),
    }


@dataclass
class _Recorder:
    states: list[VehicleState]
    events: list[tuple[float, SafetyEvent]]
    lock: threading.Lock


def run_pattern(
    node,
    namespace: str,
    kind: str,
    size_m: float,
    speed_mps: float,
    probe: bool = True,
    watch_s: float = 3.0,
) -> dict:
    """Fly the pattern through a running gateway and return the check's figures.

    rms_error_m / max_error_m: vehicle position vs the pattern at the state's stamp, while the
    plans are published. hold_after_s: from the last plan published until the vehicle is below
    0.1 m/s and stays so. rejected: the supervisor's refusals seen (probes included, named).
    """
    recorder = _Recorder([], [], threading.Lock())

    def on_state(state: VehicleState) -> None:
        with recorder.lock:
            recorder.states.append(state)

    def on_event(event: SafetyEvent) -> None:
        with recorder.lock:
            recorder.events.append((time.time(), event))

    node.subscribe(keys.VEHICLE_STATE.at(namespace), on_state, queue_size=512)
    node.subscribe(keys.VEHICLE_SAFETY.at(namespace), on_event, queue_size=512)
    publisher = node.publisher(keys.PLANNER_TRAJECTORY.at(namespace))

    start = _wait_for_flying(node, recorder)
    origin = np.array(start.pose.position)
    yaw = start.pose.yaw()
    pattern, stop_at = build_pattern(kind, origin, yaw, size_m, speed_mps)
    logger.info("flying %s of %.1f m at %.1f m/s for %.1f s", kind, size_m, speed_mps, stop_at)

    with recorder.lock:
        recorder.states.clear()
    t0 = time.time_ns()
    last_publish_ns = t0
    while node.running:
        now = time.time_ns()
        t = (now - t0) * 1e-9
        if t > stop_at:
            break
        publisher.put(horizon_trajectory(pattern, t, now, goal_id=1))
        last_publish_ns = now
        node.wait(0.1 - (time.time_ns() - now) * 1e-9)
    node.wait(watch_s)

    with recorder.lock:
        states = list(recorder.states)
        pattern_rejects = [e for _, e in recorder.events if e.decision == "reject"]
    flown = [s for s in states if s.stamp_ns <= last_publish_ns]
    errors = np.array(
        [
            np.linalg.norm(np.array(s.pose.position) - pattern.at((s.stamp_ns - t0) * 1e-9)[0])
            for s in flown
        ]
    )
    after = [s for s in states if s.stamp_ns > last_publish_ns]
    rejected = [
        {"probe": None, "reason": e.reason, "trajectory_stamp_ns": e.trajectory_stamp_ns}
        for e in pattern_rejects
    ]
    if probe and after:
        rejected += _probe(node, publisher, recorder, after[-1])
    with recorder.lock:
        final = recorder.states[-1] if recorder.states else None
        brakes = [t for t, e in recorder.events if e.decision == "brake"]
    last_publish_s = last_publish_ns * 1e-9
    return {
        "rms_error_m": float(np.sqrt(np.mean(errors**2))) if errors.size else None,
        "max_error_m": float(errors.max()) if errors.size else None,
        "hold_after_s": _hold_time(after, last_publish_ns),
        "rejected": rejected,
        "pattern": kind,
        "size_m": size_m,
        "speed_mps": speed_mps,
        "flown_s": (last_publish_ns - t0) * 1e-9,
        "samples": int(errors.size),
        "brake_after_s": next((t - last_publish_s for t in brakes if t > last_publish_s), None),
        "hold_drift_m": (
            float(np.linalg.norm(np.subtract(final.pose.position, after[-1].pose.position)))
            if final is not None and after
            else None
        ),
        "supervisor": final.supervisor if final is not None else None,
    }


def _wait_for_flying(node, recorder: _Recorder, timeout_s: float = 5.0) -> VehicleState:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and node.running:
        with recorder.lock:
            state = recorder.states[-1] if recorder.states else None
        if (
            state is not None
            and state.mode == "GUIDED"
            and state.supervisor.startswith(("holding", "tracking"))
        ):
            return state
        node.wait(0.1)
    if state is None:
        raise RuntimeError("no vehicle/state within 5 s: is the gateway running?")
    raise RuntimeError(
        f"the vehicle is not flying in GUIDED (mode {state.mode}, supervisor {state.supervisor!r}):"
        " take off first (`trustnav vehicle takeoff 1.5`)"
    )


def _hold_time(states: list[VehicleState], since_ns: int, still_mps: float = 0.1) -> float | None:
    """Seconds from ``since_ns`` until the speed drops below ``still_mps`` for good (None: still
    moving at the end of the watch)."""
    if not states:
        return None
    last_moving = max(
        (s.stamp_ns for s in states if np.linalg.norm(s.velocity) >= still_mps), default=None
    )
    still = [s for s in states if last_moving is None or s.stamp_ns > last_moving]
    return (still[0].stamp_ns - since_ns) * 1e-9 if still else None


def _probe(node, publisher, recorder: _Recorder, state: VehicleState) -> list[dict]:
    """Send the refusal probes one by one (each freshly stamped) and collect the refusals."""
    found = []
    position, yaw = np.array(state.pose.position), state.pose.yaw()
    for name in ("geofence", "nan"):
        sent = time.time()
        publisher.put_raw(codec.encode(probe_trajectories(position, yaw, time.time_ns())[name]))
        event = None
        for _ in range(20):
            node.wait(0.05)
            with recorder.lock:
                event = next(
                    (e for t, e in recorder.events if e.decision == "reject" and t >= sent), None
                )
            if event is not None:
                break
        found.append(
            {
                "probe": name,
                "reason": event.reason if event is not None else None,
                "trajectory_stamp_ns": event.trajectory_stamp_ns if event is not None else None,
            }
        )
    return found
