"""Where a camera sits on the vehicle: the body (FLU) -> camera optical transform.

Configured once per airframe (offset and roll/pitch/yaw of the imager), composed with the vehicle's
pose at capture to give each RgbdFrame its T_world_camera.
"""

import math

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from trustnav_schemas.geometry import R_FLU_OPTICAL, Pose, Vector3

#: Camera optical axes (x right, y down, z forward) in the camera's FLU "link" frame (x along the
#: optical axis, y left, z up).
R_LINK_OPTICAL = R_FLU_OPTICAL


def rotation_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """3x3 rotation Rz(yaw) Ry(pitch) Rx(roll) [rad] (URDF's fixed-axis roll-pitch-yaw)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    return rz @ ry @ rx


class CameraMount(BaseModel):
    """The imager whose geometry the frames have (the colour imager when depth is aligned to
    colour) on the body: its optical centre and the orientation of its FLU link frame.

    Angles follow URDF: the link frame is the body frame rotated by yaw about z, then pitch about
    the new y, then roll about the new x. Pitch > 0 tilts the camera down (FLU: +y points left).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    offset_m: Vector3 = Field(
        default=(0.0, 0.0, 0.0), description="[m] optical centre in the body frame (FLU)"
    )
    rpy_deg: Vector3 = Field(
        default=(0.0, 0.0, 0.0),
        description="[deg] roll, pitch (> 0: looking down), yaw (> 0: looking left) of the camera",
    )

    @field_validator("rpy_deg")
    @classmethod
    def _angles_in_range(cls, value: tuple[float, float, float]) -> tuple[float, float, float]:
        for name, angle in zip(("roll", "pitch", "yaw"), value, strict=True):
            if not -180.0 <= angle <= 180.0:
                raise ValueError(f"mount {name} must be within ±180 deg, got {angle}")
        return value

    def T_body_camera(self) -> np.ndarray:
        """4x4 transform of the camera optical frame in the body frame (float64)."""
        roll, pitch, yaw = (math.radians(a) for a in self.rpy_deg)
        transform = np.eye(4)
        transform[:3, :3] = rotation_rpy(roll, pitch, yaw) @ R_LINK_OPTICAL
        transform[:3, 3] = self.offset_m
        return transform

    def T_world_camera(self, T_world_body: Pose) -> Pose:
        """The camera optical frame in the world, given the body's pose in the world."""
        return Pose.from_matrix(T_world_body.matrix() @ self.T_body_camera())
