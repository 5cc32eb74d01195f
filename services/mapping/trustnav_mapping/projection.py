"""Depth images to world points: pinhole back-projection, range limits and downsampling.

Vectorised numpy on the camera optical frame (x right, y down, z forward); depth is z-depth in
metres with NaN (or <= 0) invalid, as RgbdFrame.depth_m() gives it.
"""

from __future__ import annotations

import numpy as np

Intrinsics = tuple[float, float, float, float]
"""(fx, fy, cx, cy) in pixels; pixel (u, v) = (column, row) has its centre at integer u, v."""


def check_pose(T_world_camera: np.ndarray) -> np.ndarray:
    """Validate a 4x4 rigid transform (finite, bottom row 0 0 0 1, rotation orthonormal with
    det +1 to 1e-3). Returns it as float64; raises ValueError naming what is wrong."""
    T = np.asarray(T_world_camera, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"T_world_camera must be 4x4, got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise ValueError("T_world_camera has non-finite entries")
    if not np.allclose(T[3], (0.0, 0.0, 0.0, 1.0), atol=1e-6):
        raise ValueError(f"T_world_camera bottom row must be [0 0 0 1], got {T[3].tolist()}")
    R = T[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-3) or abs(np.linalg.det(R) - 1.0) > 1e-3:
        raise ValueError("T_world_camera rotation is not orthonormal with det +1")
    return T


def check_intrinsics(intrinsics: Intrinsics) -> Intrinsics:
    """Validate (fx, fy, cx, cy): four finite numbers with positive focal lengths."""
    values = tuple(float(x) for x in intrinsics)
    if len(values) != 4 or not all(np.isfinite(values)):
        raise ValueError(
            f"intrinsics must be four finite numbers (fx, fy, cx, cy), got {intrinsics}"
        )
    if values[0] <= 0 or values[1] <= 0:
        raise ValueError(f"focal lengths must be positive, got fx={values[0]}, fy={values[1]}")
    return values  # type: ignore[return-value]


def subsample(image: np.ndarray, stride: int) -> np.ndarray:
    """Every stride-th pixel in both directions, starting half a stride in so that the samples are
    centred in their cells. (H, W, ...) -> (ceil((H - o) / s), ceil((W - o) / s), ...)."""
    if stride == 1:
        return image
    o = stride // 2
    return image[o::stride, o::stride]


def grid_coordinates(
    intrinsics: Intrinsics, grid_shape: tuple[int, int], stride: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """(xn (w,), yn (h,)) float32: camera-frame x / z of each column and y / z of each row of
    the grid subsample(image, stride) keeps, grid_shape = (h, w) its shape (the pixel at the
    centre of each stride cell, as subsample picks it)."""
    fx, fy, cx, cy = intrinsics
    o = stride // 2
    xn = (o + stride * np.arange(grid_shape[1], dtype=np.float32) - np.float32(cx)) / np.float32(fx)
    yn = (o + stride * np.arange(grid_shape[0], dtype=np.float32) - np.float32(cy)) / np.float32(fy)
    return xn, yn


def world_rays(
    intrinsics: Intrinsics, shape: tuple[int, int], R: np.ndarray, stride: int = 1
) -> np.ndarray:
    """World-frame direction of the pixels subsample(image, stride) keeps, scaled so that their
    camera z is 1: float32 (h, w, 3); origin + ray * depth is the pixel's world point. Built
    separably (x depends on u only, y on v only), much cheaper than rotating every vector.
    R: the 3x3 rotation of T_world_camera; shape: the full image's."""
    o = stride // 2
    grid = (len(range(o, shape[0], stride)), len(range(o, shape[1], stride)))
    xn, yn = grid_coordinates(intrinsics, grid, stride)
    R = np.asarray(R, dtype=np.float32)
    return xn[None, :, None] * R[:, 0] + yn[:, None, None] * R[:, 1] + R[:, 2]


def valid_depth(depth: np.ndarray, near_m: float, far_m: float) -> np.ndarray:
    """bool mask of finite depths within [near_m, far_m]."""
    with np.errstate(invalid="ignore"):
        return np.isfinite(depth) & (depth >= near_m) & (depth <= far_m)


def backproject(
    depth: np.ndarray,
    intrinsics: Intrinsics,
    T_world_camera: np.ndarray,
    near_m: float = 0.0,
    far_m: float = np.inf,
    stride: int = 1,
) -> np.ndarray:
    """World points of the valid pixels of a depth image.

    depth: float (H, W) z-depth [m], NaN or out of [near_m, far_m] invalid. T_world_camera: 4x4
    optical frame -> world. stride: keep every stride-th pixel. Returns float32 (N, 3) [m].
    """
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise ValueError(f"depth must be (H, W), got shape {depth.shape}")
    T = check_pose(T_world_camera)
    rays = world_rays(check_intrinsics(intrinsics), depth.shape, T[:3, :3], stride)
    d = subsample(depth, stride).astype(np.float32, copy=False)
    keep = valid_depth(d, near_m, far_m)
    return T[:3, 3].astype(np.float32) + rays[keep] * d[keep][:, None]
