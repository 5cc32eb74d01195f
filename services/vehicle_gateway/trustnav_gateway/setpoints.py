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
    # Hermite basis and its first two derivatives with respect to s.
    s2, s3 = s * s, s * s * s
    position = (
        (2 * s3 - 3 * s2 + 1) * p0
        + (s3 - 2 * s2 + s) * m0
        + (-2 * s3 + 3 * s2) * p1
        + (s3 - s2) * m1
    )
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
    position_enu: np.ndarray, time_boot_ms: int, target_system: int, target_component: int
) -> mavlink.MAVLink_set_position_target_local_ned_message:
    """SET_POSITION_TARGET_LOCAL_NED holding a position (type_mask 0x0DF8, heading kept)."""
    p = frames.enu_to_ned(position_enu)
    return mavlink.MAVLink_set_position_target_local_ned_message(
        time_boot_ms,
        target_system,
        target_component,
        mavlink.MAV_FRAME_LOCAL_NED,
        MASK_POSITION,
        *(float(c) for c in p),
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
    )
