"""Frame conversions between ArduPilot (local NED world, FRD body) and trustnav (ENU world, FLU body).

NED and FRD appear nowhere else in the stack: every MAVLink number passes through this module on
its way in or out of the gateway, so the sign conventions are checked in one place.
"""

from __future__ import annotations

import math

import numpy as np

from trustnav_schemas.geometry import matrix_to_quaternion  # Shepperd, w >= 0; re-exported

# Rotation taking NED coordinates to ENU coordinates (a swap of x/y and a flip of z). It is its own
# inverse and its own transpose.
R_ENU_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
# Rotation taking FLU body coordinates to FRD body coordinates (and back): a half-turn about x.
R_FRD_FLU = np.diag([1.0, -1.0, -1.0])


def ned_to_enu(vector_ned: np.ndarray | tuple[float, float, float]) -> np.ndarray:
    """A position or velocity in NED, shape (..., 3), to ENU (..., 3): (n, e, d) -> (e, n, -d)."""
    v = np.asarray(vector_ned, dtype=np.float64)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


def enu_to_ned(vector_enu: np.ndarray | tuple[float, float, float]) -> np.ndarray:
    """A position or velocity in ENU, shape (..., 3), to NED (..., 3): (e, n, u) -> (n, e, -u)."""
    # The swap-and-flip is an involution, so the same formula serves both directions.
    return ned_to_enu(vector_enu)


def frd_to_flu(vector_frd: np.ndarray | tuple[float, float, float]) -> np.ndarray:
    """A body-frame vector in FRD, shape (..., 3), to FLU (..., 3): (x, y, z) -> (x, -y, -z)."""
    v = np.asarray(vector_frd, dtype=np.float64)
    return np.stack([v[..., 0], -v[..., 1], -v[..., 2]], axis=-1)


def flu_to_frd(vector_flu: np.ndarray | tuple[float, float, float]) -> np.ndarray:
    """A body-frame vector in FLU, shape (..., 3), to FRD (..., 3); the same half-turn about x."""
    return frd_to_flu(vector_flu)


def wrap_angle(angle_rad: float) -> float:
    """An angle wrapped into [-pi, pi) [rad]."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def yaw_ned_to_enu(yaw_ned_rad: float) -> float:
    """ArduPilot heading (0 = north, clockwise positive) to ENU yaw (0 = east, counter-clockwise).

    North in NED (0) is pi/2 in ENU; east in NED (pi/2) is 0 in ENU.
    """
    return wrap_angle(math.pi / 2.0 - yaw_ned_rad)


def yaw_enu_to_ned(yaw_enu_rad: float) -> float:
    """ENU yaw (0 = east, counter-clockwise) to ArduPilot heading (0 = north, clockwise) [rad]."""
    return wrap_angle(math.pi / 2.0 - yaw_enu_rad)


def euler_zyx_to_matrix(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """Rotation matrix (3, 3) of intrinsic Z-Y-X Euler angles: R = Rz(yaw) @ Ry(pitch) @ Rx(roll)."""
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def matrix_to_euler_zyx(rotation: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) [rad] of a rotation matrix (3, 3), the inverse of euler_zyx_to_matrix."""
    r = np.asarray(rotation, dtype=np.float64)
    pitch = -math.asin(max(-1.0, min(1.0, r[2, 0])))
    roll = math.atan2(r[2, 1], r[2, 2])
    yaw = math.atan2(r[1, 0], r[0, 0])
    return roll, pitch, yaw


def quaternion_to_matrix(quaternion_wxyz: tuple[float, float, float, float]) -> np.ndarray:
    """Rotation matrix (3, 3) of a quaternion [w, x, y, z] (normalised here)."""
    w, x, y, z = np.asarray(quaternion_wxyz, dtype=np.float64) / np.linalg.norm(quaternion_wxyz)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def attitude_ned_to_quaternion_enu(
    roll_rad: float, pitch_rad: float, yaw_rad: float
) -> tuple[float, float, float, float]:
    """ArduPilot ATTITUDE (roll, pitch, yaw of FRD body in NED) -> quaternion [w, x, y, z] FLU->ENU.

    R_enu_flu = R_enu_ned @ R_ned_frd @ R_frd_flu, where R_ned_frd = Rz(yaw) Ry(pitch) Rx(roll).
    """
    r_ned_frd = euler_zyx_to_matrix(roll_rad, pitch_rad, yaw_rad)
    return matrix_to_quaternion(R_ENU_NED @ r_ned_frd @ R_FRD_FLU)


def quaternion_enu_to_attitude_ned(
    quaternion_wxyz: tuple[float, float, float, float],
) -> tuple[float, float, float]:
    """Quaternion [w, x, y, z] FLU->ENU -> (roll, pitch, yaw) [rad] of FRD body in NED."""
    r_enu_flu = quaternion_to_matrix(quaternion_wxyz)
    return matrix_to_euler_zyx(R_ENU_NED @ r_enu_flu @ R_FRD_FLU)
