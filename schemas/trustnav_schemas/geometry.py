"""Small geometry types shared by every message: vectors, unit quaternions, poses, intrinsics.

Conventions: SI units; world frame ENU (z up); body FLU; camera optical (x right, y down, z
forward); quaternions are Hamilton [w, x, y, z] rotating child-frame vectors into the parent frame.
"""

import math
from typing import Annotated

import numpy as np
from pydantic import AfterValidator, BaseModel, ConfigDict, Field

#: A finite 3-vector.
Vector3 = tuple[
    Annotated[float, Field(allow_inf_nan=False)],
    Annotated[float, Field(allow_inf_nan=False)],
    Annotated[float, Field(allow_inf_nan=False)],
]

UNIT_QUATERNION_TOLERANCE = 1e-3


def _check_unit(q: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
    norm = math.sqrt(sum(c * c for c in q))
    if abs(norm - 1.0) > UNIT_QUATERNION_TOLERANCE:
        raise ValueError(f"quaternion [w, x, y, z] must have unit norm, got norm {norm:.6f}")
    return q


#: A unit quaternion [w, x, y, z] (norm within 1e-3 of 1).
Quaternion = Annotated[
    tuple[
        Annotated[float, Field(allow_inf_nan=False)],
        Annotated[float, Field(allow_inf_nan=False)],
        Annotated[float, Field(allow_inf_nan=False)],
        Annotated[float, Field(allow_inf_nan=False)],
    ],
    AfterValidator(_check_unit),
]


class Pose(BaseModel):
    """Pose of a child frame in a parent frame: p_parent = R(orientation) p_child + position."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    position: Vector3 = Field(description="[m] origin of the child frame in the parent frame")
    orientation: Quaternion = Field(
        default=(1.0, 0.0, 0.0, 0.0),
        description="unit quaternion [w, x, y, z] rotating child-frame vectors into the parent frame",
    )

    def matrix(self) -> np.ndarray:
        """4x4 homogeneous transform T_parent_child (float64)."""
        transform = np.eye(4)
        transform[:3, :3] = quaternion_to_matrix(self.orientation)
        transform[:3, 3] = self.position
        return transform

    @classmethod
    def from_matrix(cls, transform: np.ndarray) -> "Pose":
        """From a 4x4 homogeneous transform whose rotation block is orthonormal."""
        transform = np.asarray(transform, dtype=np.float64)
        if transform.shape != (4, 4):
            raise ValueError(f"pose matrix must be 4x4, got {transform.shape}")
        return cls(
            position=tuple(float(v) for v in transform[:3, 3]),
            orientation=matrix_to_quaternion(transform[:3, :3]),
        )

    def yaw(self) -> float:
        """[rad] heading about world z of the child's x axis, from world +x, counter-clockwise."""
        return yaw_of(self.orientation)


class Intrinsics(BaseModel):
    """Pinhole intrinsics of an undistorted image: u = fx x/z + cx, v = fy y/z + cy (optical frame)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    width: int = Field(gt=0, description="[px] image width")
    height: int = Field(gt=0, description="[px] image height")
    fx: float = Field(gt=0, allow_inf_nan=False, description="[px] focal length along x")
    fy: float = Field(gt=0, allow_inf_nan=False, description="[px] focal length along y")
    cx: float = Field(
        allow_inf_nan=False, description="[px] principal point x (pixel centres at integers)"
    )
    cy: float = Field(allow_inf_nan=False, description="[px] principal point y")

    def focal_centre(self) -> tuple[float, float, float, float]:
        """(fx, fy, cx, cy) [px], the form the mapping and the planner's projections take."""
        return (self.fx, self.fy, self.cx, self.cy)

    def matrix(self) -> np.ndarray:
        """3x3 camera matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def scaled(self, width: int, height: int) -> "Intrinsics":
        """The same camera resampled to width x height."""
        sx, sy = width / self.width, height / self.height
        return Intrinsics(
            width=width,
            height=height,
            fx=self.fx * sx,
            fy=self.fy * sy,
            cx=(self.cx + 0.5) * sx - 0.5,
            cy=(self.cy + 0.5) * sy - 0.5,
        )


#: The camera optical axes (x right, y down, z forward) in the FLU frame the camera looks along (x
#: forward, y left, z up): optical x = -y, optical y = -z, optical z = x. R_flu_optical.
R_FLU_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
R_FLU_OPTICAL.flags.writeable = False


def optical_pose(position, yaw: float, pitch: float = 0.0) -> np.ndarray:
    """T_world_camera (4x4 float64) of a camera at ``position`` [m, world ENU] whose optical axis
    points along ``yaw`` [rad, about world z from +x], tilted up by ``pitch`` [rad], no roll: the
    optical frame of a level camera, or of one on a gimbal that only pitches."""
    cy, sy = math.cos(yaw), math.sin(yaw)
    cp, sp = math.cos(pitch), math.sin(pitch)
    yawed = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    pitched_up = np.array([[cp, 0.0, -sp], [0.0, 1.0, 0.0], [sp, 0.0, cp]])  # about y (left)
    T = np.eye(4)
    T[:3, :3] = yawed @ pitched_up @ R_FLU_OPTICAL
    T[:3, 3] = np.asarray(position, dtype=np.float64).reshape(3)
    return T


def quaternion_to_matrix(q: tuple[float, float, float, float] | np.ndarray) -> np.ndarray:
    """3x3 rotation matrix of a unit quaternion [w, x, y, z]."""
    w, x, y, z = (float(c) for c in q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quaternion(rotation: np.ndarray) -> tuple[float, float, float, float]:
    """Unit quaternion [w, x, y, z] (w >= 0) of a 3x3 rotation matrix (Shepperd's method)."""
    m = np.asarray(rotation, dtype=np.float64)
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0:
        s = 2.0 * math.sqrt(trace + 1.0)
        q = (0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s)
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = ((m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s)
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = ((m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = ((m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s)
    arr = np.array(q)
    arr /= np.linalg.norm(arr)
    if arr[0] < 0:
        arr = -arr
    return tuple(float(c) for c in arr)


def quaternion_from_yaw(yaw: float) -> tuple[float, float, float, float]:
    """[w, x, y, z] of a rotation by ``yaw`` [rad] about z."""
    return (math.cos(yaw / 2.0), 0.0, 0.0, math.sin(yaw / 2.0))


def yaw_of(q: tuple[float, float, float, float]) -> float:
    """[rad] yaw (rotation about z, ZYX convention) of a unit quaternion [w, x, y, z]."""
    w, x, y, z = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
