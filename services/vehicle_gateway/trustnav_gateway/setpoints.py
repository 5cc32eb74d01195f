"""Trajectory sampling and the SET_POSITION_TARGET_LOCAL_NED setpoints streamed to the autopilot.

A plan is a time-stamped polyline; the gateway samples it at the current time with a cubic
Hermite spline (position, velocity and its acceleration) and converts the sample to NED.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from trustnav_gateway import frames

# type_mask bits of SET_POSITION_TARGET_LOCAL_NED: a set bit means "ignore this field".
IGNORE_POSITION = 0x0007
IGNORE_VELOCITY = 0x0038
IGNORE_ACCELERATION = 0x01C0
FORCE_SET = 0x0200
IGNORE_YAW = 0x0400
IGNORE_YAW_RATE = 0x0800
#: Position + velocity + acceleration, heading left to the autopilot.
MASK_PVA = IGNORE_YAW | IGNORE_YAW_RATE  # 0x0C00
#: Position + velocity + acceleration + yaw (along the path).
MASK_PVA_YAW = IGNORE_YAW_RATE  # 0x0800
#: Position only: fly to the point and hold it (the hold setpoint).
MASK_POSITION = IGNORE_VELOCITY | IGNORE_ACCELERATION | IGNORE_YAW | IGNORE_YAW_RATE  # 0x0DF8
#: Position and yaw: hold the point, turn to a heading (a hold that looks, supervisor rule 9).
MASK_POSITION_YAW = IGNORE_VELOCITY | IGNORE_ACCELERATION | IGNORE_YAW_RATE  # 0x09F8

#: Below this horizontal speed [m/s] the path direction is noise, so the yaw is kept.
YAW_MIN_SPEED_MPS = 0.2


@dataclass(frozen=True)
class Plan:
    """A plan in the form the gateway flies: waypoint i at stamp_ns + i * dt_s, world ENU.

    waypoints [m] (H, 3) and velocities [m/s] (H, 3), float64; velocities are differentiated from
    the waypoints when the planner sent none.
    """

    stamp_ns: int
    dt_s: float
    waypoints: np.ndarray
    velocities: np.ndarray

    @classmethod
    def from_arrays(
        cls, stamp_ns: int, dt_s: float, waypoints: np.ndarray, velocities: np.ndarray | None
    ) -> Plan:
        points = np.array(waypoints, dtype=np.float64)
        if velocities is None:
            speeds = (
                np.gradient(points, dt_s, axis=0) if len(points) >= 2 else np.zeros_like(points)
            )
        else:
            speeds = np.array(velocities, dtype=np.float64)
        return cls(stamp_ns=int(stamp_ns), dt_s=float(dt_s), waypoints=points, velocities=speeds)

    @property
    def duration_s(self) -> float:
        return (len(self.waypoints) - 1) * self.dt_s

    def accelerations(self) -> np.ndarray:
        """[m/s^2] (H, 3) finite-difference accelerations of the velocity profile."""
        if len(self.velocities) < 2:
            return np.zeros_like(self.velocities)
        return np.gradient(self.velocities, self.dt_s, axis=0)


@dataclass(frozen=True)
class Sample:
    """The plan at one instant: position [m], velocity [m/s], acceleration [m/s^2] (3,) world ENU;
    yaw [rad] ENU along the horizontal velocity, or None when moving too slowly to tell."""

    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    yaw: float | None
    finished: bool


def sample(plan: Plan, now_ns: int) -> Sample:
    """Cubic Hermite interpolation of ``plan`` at ``now_ns``; clamped to its first and last point.

    Past the end the sample is the last waypoint at rest (finished=True).
    """
    t = (now_ns - plan.stamp_ns) * 1e-9
    last = len(plan.waypoints) - 1
    if t >= plan.duration_s:
        zero = np.zeros(3)
        return Sample(plan.waypoints[last].copy(), zero, zero.copy(), None, finished=True)
    t = max(t, 0.0)
    i = min(int(t / plan.dt_s), last - 1)
    h = plan.dt_s
    s = (t - i * h) / h
    p0, p1 = plan.waypoints[i], plan.waypoints[i + 1]
    m0, m1 = plan.velocities[i] * h, plan.velocities[i + 1] * h
    w0, w1, w2, w3 = _hermite_weights(s)
    position = w0 * p0 + w1 * m0 + w2 * p1 + w3 * m1
    # First two derivatives of the Hermite basis with respect to s.
    s2 = s * s
    d1 = (
        (6 * s2 - 6 * s) * p0
        + (3 * s2 - 4 * s + 1) * m0
        + (-6 * s2 + 6 * s) * p1
        + (3 * s2 - 2 * s) * m1
    )
    d2 = (12 * s - 6) * p0 + (6 * s - 4) * m0 + (-12 * s + 6) * p1 + (6 * s - 2) * m1
    velocity = d1 / h
    acceleration = d2 / (h * h)
    speed_xy = math.hypot(velocity[0], velocity[1])
    yaw = math.atan2(velocity[1], velocity[0]) if speed_xy >= YAW_MIN_SPEED_MPS else None
    return Sample(position, velocity, acceleration, yaw, finished=False)


def _hermite_weights(s):
    """Cubic Hermite basis at s in [0, 1] (float or array): weights of p0, m0, p1, m1."""
    s2, s3 = s * s, s * s * s
    return 2 * s3 - 3 * s2 + 1, s3 - 2 * s2 + s, -2 * s3 + 3 * s2, s3 - s2


def flown_path(plan: Plan, from_ns: int, spacing_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The positions sample() will command from ``from_ns`` to the plan's end, densely.

    Returns points [m] (N, 3) world ENU, consecutive ones at most ``spacing_m`` apart along the
    curve, starting with the plan at ``from_ns`` and ending with its last waypoint, and where each
    lies in the plan as a fractional waypoint index u (N,): waypoint i is u = i, 2.5 is halfway (in
    time) from waypoint 2 to 3. Before the stamp the path starts at waypoint 0.

    Segment i is cut into n pieces with n >= max|dP/ds| / spacing_m, where for the Hermite curve
    |dP/ds| <= 1.5 |p1 - p0| + |m0| + |m1| (6s(1-s) <= 1.5, and both tangent weights are <= 1 in
    size on [0, 1]), so no piece is longer than ``spacing_m`` however the curve bends.
    """
    if not (math.isfinite(spacing_m) and spacing_m > 0):
        raise ValueError(f"spacing_m must be finite and > 0, got {spacing_m}")
    if len(plan.waypoints) < 2:
        raise ValueError(f"a path needs at least 2 waypoints, got {len(plan.waypoints)}")
    points, h = plan.waypoints, plan.dt_s
    last = len(points) - 1
    u0 = min(max((from_ns - plan.stamp_ns) * 1e-9 / h, 0.0), float(last))
    segments = np.arange(min(int(u0), last - 1), last)
    tangents = np.linalg.norm(plan.velocities, axis=1) * h
    bound = (
        1.5 * np.linalg.norm(points[segments + 1] - points[segments], axis=1)
        + tangents[segments]
        + tangents[segments + 1]
    )
    pieces = np.maximum(1, np.ceil(bound / spacing_m)).astype(np.int64)
    starts = np.repeat(np.cumsum(pieces) - pieces, pieces)
    step = np.arange(int(pieces.sum())) - starts
    u = np.repeat(segments, pieces) + step / np.repeat(pieces, pieces)
    u = np.concatenate([[u0], u[u > u0], [float(last)] if u0 < last else []])
    i = np.minimum(u.astype(np.int64), last - 1)
    s = (u - i)[:, None]
    w0, w1, w2, w3 = _hermite_weights(s)
    velocities = plan.velocities * h
    path = w0 * points[i] + w1 * velocities[i] + w2 * points[i + 1] + w3 * velocities[i + 1]
    return path, u


def stopping_point(
    position: np.ndarray, velocity: np.ndarray, deceleration_mps2: float
) -> np.ndarray:
    """Where a vehicle at ``position`` [m] moving at ``velocity`` [m/s] (3,) stops when it brakes at
    ``deceleration_mps2``: p + v |v| / (2 a). Holding there brakes smoothly instead of overshooting
    and flying back to the point where the brake began."""
    v = np.asarray(velocity, dtype=np.float64)
    return np.asarray(position, dtype=np.float64) + v * np.linalg.norm(v) / (
        2.0 * deceleration_mps2
    )


def tracking_setpoint(
    sample_: Sample,
    time_boot_ms: int,
    target_system: int,
    target_component: int,
    yaw_along_path: bool,
    last_yaw_enu: float | None,
) -> mavlink.MAVLink_set_position_target_local_ned_message:
    """SET_POSITION_TARGET_LOCAL_NED with position, velocity and acceleration (MAV_FRAME_LOCAL_NED).

    With yaw_along_path the heading follows the horizontal velocity (0x0800), holding
    ``last_yaw_enu`` when slow; otherwise the autopilot keeps its heading (0x0C00).
    """
    yaw_enu = sample_.yaw if sample_.yaw is not None else last_yaw_enu
    use_yaw = yaw_along_path and yaw_enu is not None
    p, v, a = (
        frames.enu_to_ned(x) for x in (sample_.position, sample_.velocity, sample_.acceleration)
    )
    return mavlink.MAVLink_set_position_target_local_ned_message(
        time_boot_ms,
        target_system,
        target_component,
        mavlink.MAV_FRAME_LOCAL_NED,
        MASK_PVA_YAW if use_yaw else MASK_PVA,
        *(float(c) for c in p),
        *(float(c) for c in v),
        *(float(c) for c in a),
        frames.yaw_enu_to_ned(yaw_enu) if use_yaw else 0.0,
        0.0,
    )


def hold_setpoint(
    position_enu: np.ndarray,
    time_boot_ms: int,
    target_system: int,
    target_component: int,
    yaw_enu: float | None = None,
) -> mavlink.MAVLink_set_position_target_local_ned_message:
    """SET_POSITION_TARGET_LOCAL_NED holding a position: heading kept (type_mask 0x0DF8), or
    turned to ``yaw_enu`` [rad, ENU] (0x09F8)."""
    p = frames.enu_to_ned(position_enu)
    return mavlink.MAVLink_set_position_target_local_ned_message(
        time_boot_ms,
        target_system,
        target_component,
        mavlink.MAV_FRAME_LOCAL_NED,
        MASK_POSITION if yaw_enu is None else MASK_POSITION_YAW,
        *(float(c) for c in p),
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0 if yaw_enu is None else frames.yaw_enu_to_ned(yaw_enu),
        0.0,
    )
