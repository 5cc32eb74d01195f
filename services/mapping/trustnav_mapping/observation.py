"""One frame's evidence for the fused map: depth hits, the paper's virtual obstacles, free space.

Reliability stages (paper, "Reliability cost"): pixels with M <= tau_h are back-projected along
their rays at every virtual depth and join the depth points as hard obstacles; tau_h < M <= tau_s
go to the soft layer the same way; only pixels with M > tau_s (or every pixel when no map is
given) may carve free space, so an unreliable reading never clears an obstacle.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from trustnav_mapping.config import MappingConfig
from trustnav_mapping.projection import (
    Intrinsics,
    backproject,
    check_intrinsics,
    check_pose,
    subsample,
    world_rays,
)


@dataclass(frozen=True)
class Observation:
    """World-frame evidence of one frame. Every array is float32 (N, 3) [m]."""

    camera_position: np.ndarray
    depth_points: np.ndarray
    virtual_hard: np.ndarray
    virtual_soft: np.ndarray
    free_points: np.ndarray
    #: pixels (after striding) per class: "hard", "soft", "reliable", "invalid_depth"
    pixel_counts: dict[str, int]


def reliability_as_float(reliability: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Validate a reliability map and return it as float32 in [0, 1].

    reliability: uint8 (H, W) 0..255 or float (H, W) in [0, 1]; shape must equal the depth's.
    Raises ValueError naming what is wrong."""
    m = np.asarray(reliability)
    if m.shape != shape:
        raise ValueError(f"reliability map has shape {m.shape}, depth has {shape}")
    if m.dtype == np.uint8:
        return m.astype(np.float32) / 255.0
    if not np.issubdtype(m.dtype, np.floating):
        raise ValueError(f"reliability must be uint8 or float, got dtype {m.dtype}")
    m = m.astype(np.float32, copy=False)
    if not np.all(np.isfinite(m)) or m.min(initial=0.0) < 0.0 or m.max(initial=0.0) > 1.0:
        raise ValueError("reliability must be finite and within [0, 1]")
    return m


def observe(
    config: MappingConfig,
    depth: np.ndarray,
    intrinsics: Intrinsics,
    T_world_camera: np.ndarray,
    reliability: np.ndarray | None = None,
    clear_free_space: bool = True,
) -> Observation:
    """Turn one depth frame (and its reliability map) into world-frame evidence.

    depth: float (H, W) z-depth [m], NaN invalid. reliability: (H, W) M, low = unreliable, or None
    (depth only: every pixel is trusted). clear_free_space: False adds obstacles only (used when a
    frame's reliability map is missing while the service otherwise has them).

    Depth points come from every config.stride_for()-th pixel (rays under a voxel apart at
    far_m). Points along rays (virtual obstacles and free space) are placed at the depths
    config.virtual_depths() gives, from pixels on a grid half as coarse (so that the stride each
    depth needs is met closely) and at each depth t only from every ray_strides()-th of those:
    neighbouring samples stay under a voxel apart in every direction, so no voxel in the frustum
    is skipped and none is sampled needlessly often. pixel_counts are on that finer grid.
    """
    depth = np.asarray(depth)
    if depth.ndim != 2 or depth.shape[0] < 2 or depth.shape[1] < 2:
        raise ValueError(f"depth must be (H, W) with H, W >= 2, got shape {depth.shape}")
    if not np.issubdtype(depth.dtype, np.floating):
        raise ValueError(f"depth must be float metres, got dtype {depth.dtype}")
    intrinsics = check_intrinsics(intrinsics)
    T = check_pose(T_world_camera)
    m = None if reliability is None else reliability_as_float(reliability, depth.shape)

    stride = config.stride_for(intrinsics[0], intrinsics[1])
    base = max(1, stride // 2)
    d = subsample(depth, base).astype(np.float32)
    rays = world_rays(intrinsics, depth.shape, T[:3, :3], base)
    origin = T[:3, 3].astype(np.float32)
    with np.errstate(invalid="ignore"):
        finite = np.isfinite(d) & (d > 0) & (d <= config.max_depth_m)
    if m is None:
        hard = soft = np.zeros(d.shape, dtype=bool)
        reliable = np.ones(d.shape, dtype=bool)
    else:
        ms = subsample(m, base)
        hard = ms <= config.tau_hard
        soft = (ms > config.tau_hard) & (ms <= config.tau_soft)
        reliable = ms > config.tau_soft

    depth_points = backproject(depth, intrinsics, T, config.near_m, config.far_m, stride)

    depths = config.virtual_depths()
    strides = ray_strides(config, depths, min(intrinsics[0], intrinsics[1]), base)
    free = np.zeros((0, 3), dtype=np.float32)
    if clear_free_space:
        carve = reliable & finite
        # Carve up to a margin short of the surface, or to far_m for longer readings.
        limit = np.where(carve, np.minimum(d - config.surface_margin_m, config.far_m), -np.inf)
        free = _along_rays(rays, carve, depths, strides, origin, limit.astype(np.float32))
    return Observation(
        camera_position=origin,
        depth_points=depth_points,
        virtual_hard=_along_rays(rays, hard, depths, strides, origin),
        virtual_soft=_along_rays(rays, soft, depths, strides, origin),
        free_points=free,
        pixel_counts={
            "hard": int(hard.sum()),
            "soft": int(soft.sum()),
            "reliable": int(reliable.sum()),
            "invalid_depth": int((~finite).sum()),
        },
    )


def ray_strides(
    config: MappingConfig, depths: np.ndarray, focal: float, base: int = 1
) -> np.ndarray:
    """int (D,) stride, in pixels of an image already thinned by ``base``, at each depth so that
    neighbouring rays are under 0.9 voxel apart there."""
    pixels = np.floor(0.9 * config.resolution_m * focal / depths)
    return np.maximum(1, pixels // base).astype(np.int64)


def _along_rays(
    rays: np.ndarray,
    select: np.ndarray,
    depths: np.ndarray,
    strides: np.ndarray,
    origin: np.ndarray,
    limit: np.ndarray | None = None,
) -> np.ndarray:
    """World points at each depth t along the rays (h, w, 3) of the selected pixels (h, w), thinned
    to the stride of that depth; with ``limit`` (h, w) only where t <= limit. float32 (N, 3)."""
    chunks = []
    if select.any():
        for s in np.unique(strides):
            t = depths[strides == s]
            mask = subsample(select, int(s))
            r = subsample(rays, int(s))[mask]
            if limit is None:
                chunks.append((r[:, None, :] * t[None, :, None]).reshape(-1, 3))
                continue
            ray_index, depth_index = np.nonzero(
                t[None, :] <= subsample(limit, int(s))[mask][:, None]
            )
            chunks.append(r[ray_index] * t[depth_index][:, None])
    if not chunks:
        return np.zeros((0, 3), dtype=np.float32)
    return np.concatenate(chunks) + origin
