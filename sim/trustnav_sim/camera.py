"""A D455-like pinhole stereo camera: intrinsics, camera poses and the rays of every pixel.

Poses are T_world_camera (4x4) in the camera OPTICAL frame: x right, y down, z forward. Pixel
(u, v) looks along ((u - cx) / fx, (v - cy) / fy, 1), so a ray's length-1 step in z is depth."""

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CameraModel:
    """width x height pixels, horizontal and vertical fields of view [deg] (fx and fy come from
    them separately, as on a D455 whose 87x58 deg field does not have a 4:3 aspect), stereo
    baseline [m] (the right camera sits at +baseline along the camera x axis)."""

    width: int = 320
    height: int = 240
    hfov_deg: float = 87.0
    vfov_deg: float = 58.0
    baseline_m: float = 0.095

    def __post_init__(self) -> None:
        if self.width < 16 or self.height < 16:
            raise ValueError(
                f"camera resolution must be at least 16x16, got {self.width}x{self.height}"
            )
        for name in ("hfov_deg", "vfov_deg"):
            fov = getattr(self, name)
            if not 10.0 <= fov <= 150.0:
                raise ValueError(f"{name} must be between 10 and 150 degrees, got {fov}")
        if not 0.0 < self.baseline_m <= 1.0:
            raise ValueError(f"baseline_m must be in (0, 1] m, got {self.baseline_m}")

    def intrinsics(self) -> tuple[float, float, float, float]:
        """(fx, fy, cx, cy) in pixels; pixel centres at integer coordinates."""
        fx = (self.width / 2) / math.tan(math.radians(self.hfov_deg) / 2)
        fy = (self.height / 2) / math.tan(math.radians(self.vfov_deg) / 2)
        return fx, fy, (self.width - 1) / 2, (self.height - 1) / 2

    def directions_camera(self) -> np.ndarray:
        """float32 (H, W, 3): per-pixel ray directions in the optical frame, z component 1."""
        return pixel_directions(self.width, self.height, self.intrinsics())

    def rays(self, T_world_camera: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World-frame ray origins float32 (H, W, 3) and directions float32 (H, W, 3); a
        direction has unit z in the camera frame, so the hit distance along it is the z-depth."""
        T = np.asarray(T_world_camera, dtype=np.float64)
        if T.shape != (4, 4):
            raise ValueError(f"T_world_camera must be 4x4, got {T.shape}")
        dirs = (self.directions_camera().reshape(-1, 3) @ T[:3, :3].T.astype(np.float32)).reshape(
            self.height, self.width, 3
        )
        origins = np.broadcast_to(T[:3, 3].astype(np.float32), dirs.shape)
        return np.ascontiguousarray(origins), dirs


def pixel_directions(
    width: int, height: int, intrinsics: tuple[float, float, float, float]
) -> np.ndarray:
    """float32 (height, width, 3): optical-frame ray of each pixel ((u - cx) / fx, (v - cy) / fy, 1)."""
    fx, fy, cx, cy = intrinsics
    d = np.empty((height, width, 3), dtype=np.float32)
    d[..., 0] = ((np.arange(width, dtype=np.float64) - cx) / fx)[None, :]
    d[..., 1] = ((np.arange(height, dtype=np.float64) - cy) / fy)[:, None]
    d[..., 2] = 1.0
    return d


def right_camera_pose(T_world_camera: np.ndarray, baseline_m: float) -> np.ndarray:
    """The right stereo camera: the left pose moved +baseline along its own x axis."""
    T = np.array(T_world_camera, dtype=np.float64)
    T[:3, 3] += T[:3, 0] * baseline_m
    return T
