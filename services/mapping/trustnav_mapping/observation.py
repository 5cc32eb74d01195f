"""One frame's evidence for the fused map: depth hits, the paper's virtual obstacles, free space.

Reliability stages (paper, "Reliability cost"): pixels with M <= tau_h are back-projected along
their rays at every virtual depth and join the depth points as hard obstacles; tau_h < M <= tau_s
go to the soft layer the same way; only pixels with M > tau_s (or every pixel when no map is
given) may carve free space, so an unreliable reading never clears an obstacle. By default
(virtual_start="border") a region's virtual depths begin shortly before the surface around it
(virtual_start_depths) rather than at the camera.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from trustnav_mapping.config import MappingConfig
from trustnav_mapping.projection import (
    Intrinsics,
    backproject,
    check_intrinsics,
    check_pose,
    subsample,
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
    # min and max are NaN when any entry is: the comparisons then fail too (two passes, not three).
    if m.size and not (m.min() >= 0.0 and m.max() <= 1.0):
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
    samples = ray_samples(
        intrinsics, d.shape, base, tuple(depths.tolist()), tuple(strides.tolist())
    )
    rotation = np.ascontiguousarray(T[:3, :3].T, dtype=np.float32)
    virtual_hard = virtual_soft = free = np.zeros((0, 3), dtype=np.float32)
    if m is not None:
        code = np.take(
            (hard.view(np.uint8) | (soft.view(np.uint8) << 1)).reshape(-1), samples.pixel
        )
        virtual = np.flatnonzero(code)
        if config.virtual_start == "border":
            start = virtual_start_depths(
                d,
                hard | soft,
                reliable & finite,
                config.near_m,
                config.virtual_margin_m,
                config.virtual_border_px,
            )
            # Samples before their region's surface are no evidence.
            pixel = np.take(samples.pixel, virtual)
            virtual = virtual[np.take(samples.depth, virtual) >= np.take(start.reshape(-1), pixel)]
        kind = np.take(code, virtual)
        virtual_hard = samples.points(virtual[kind == 1], rotation, origin)
        virtual_soft = samples.points(virtual[kind == 2], rotation, origin)
    if clear_free_space:
        # Carve up to a margin short of the surface, or to far_m for longer readings.
        limit = np.minimum(d - np.float32(config.surface_margin_m), np.float32(config.far_m))
        limit[~(reliable & finite)] = -np.inf
        carved = samples.depth <= np.take(limit.reshape(-1), samples.pixel)
        free = samples.points(np.flatnonzero(carved), rotation, origin)
    return Observation(
        camera_position=origin,
        depth_points=depth_points,
        virtual_hard=virtual_hard,
        virtual_soft=virtual_soft,
        free_points=free,
        pixel_counts={
            "hard": int(hard.sum()),
            "soft": int(soft.sum()),
            "reliable": int(reliable.sum()),
            "invalid_depth": int((~finite).sum()),
        },
    )


def virtual_start_depths(
    depth: np.ndarray,
    unreliable: np.ndarray,
    trusted: np.ndarray,
    near_m: float,
    margin_m: float,
    border_px: int,
) -> np.ndarray:
    """float32 (h, w): the z-depth [m] at which each pixel's virtual points begin.

    Each 8-connected region of unreliable pixels is held by the surface around it (a window's
    wall, a mirror's frame, the floor under a pane of glass). A pixel's virtual points begin
    margin_m before the nearest trusted depth (reliable and valid) read in a ring border_px wide
    around its region in the same image column (the wall above and below a mirror on a side wall,
    the floor under a pane), or in the whole ring where that column has none; free space seen in
    front of the surface stays free. A region cut by the image edge (part of its border unseen)
    is trusted only in columns with a ring pixel below it (it stands on something seen, like a
    glass wall on the floor); its other columns, regions without a trusted ring, and every pixel
    outside the regions keep the whole ray from near_m, as the paper places them."""
    from scipy import ndimage

    near = np.float32(near_m)
    labels, n = ndimage.label(unreliable, structure=np.ones((3, 3), dtype=bool))
    if n == 0:
        return np.full(depth.shape, near)
    # A ring pixel is read for the (highest-numbered) region within border_px of it.
    around = ndimage.maximum_filter(labels, size=2 * border_px + 1, mode="constant")
    ring = trusted & (labels == 0) & (around > 0)
    ring_rows, ring_cols = np.nonzero(ring)
    ring_label = around[ring_rows, ring_cols]
    ring_depth = depth[ring_rows, ring_cols].astype(np.float32)
    region = np.full(n + 1, np.inf, dtype=np.float32)
    np.minimum.at(region, ring_label, ring_depth)
    width = depth.shape[1]
    column = np.full((n + 1, width), np.inf, dtype=np.float32)
    np.minimum.at(column, (ring_label, ring_cols), ring_depth)
    inside = np.flatnonzero(labels)
    label = labels.reshape(-1)[inside]
    rows, cols = np.divmod(inside, width)
    # Whether a column of a region has trusted ground under it: a ring pixel below its lowest
    # pixel there (image rows grow downwards).
    lowest = np.full((n + 1, width), -1, dtype=np.int64)
    np.maximum.at(lowest, (label, cols), rows)
    ring_lowest = np.full((n + 1, width), -1, dtype=np.int64)
    np.maximum.at(ring_lowest, (ring_label, ring_cols), ring_rows)
    grounded = ring_lowest > lowest
    edge = np.zeros(n + 1, dtype=bool)
    edge[np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]])] = True
    surface = column[label, cols]
    # A region inside the image: its column's ring, else its whole ring. A region cut by the
    # image edge: only columns with trusted ground under them (a pane standing on the floor);
    # elsewhere its border may lie outside the view, and near_m stays.
    surface = np.where(np.isfinite(surface), surface, np.where(edge[label], np.inf, region[label]))
    surface[edge[label] & ~grounded[label, cols]] = np.inf
    known = np.isfinite(surface)
    start = np.full(depth.size, near, dtype=np.float32)
    start[inside[known]] = np.maximum(surface[known] - np.float32(margin_m), near)
    return start.reshape(depth.shape)


def ray_strides(
    config: MappingConfig, depths: np.ndarray, focal: float, base: int = 1
) -> np.ndarray:
    """int (D,) stride, in pixels of an image already thinned by ``base``, at each depth so that
    neighbouring rays are under 0.9 voxel apart there."""
    pixels = np.floor(0.9 * config.resolution_m * focal / depths)
    return np.maximum(1, pixels // base).astype(np.int64)


@dataclass(frozen=True)
class RaySamples:
    """Where points along rays go (virtual obstacles, free space), for one camera geometry: sample
    j lies on the ray of base-grid pixel ``pixel[j]`` (flat index) at z-depth ``depth[j]``, at
    ``offset[j]`` in the camera frame [m]. Read-only: cached and shared between frames."""

    pixel: np.ndarray  # intp (N,)
    depth: np.ndarray  # float32 (N,)
    offset: np.ndarray  # float32 (N, 3)

    def points(self, index: np.ndarray, rotation_t: np.ndarray, origin: np.ndarray) -> np.ndarray:
        """World points float32 (n, 3) of the samples ``index``; rotation_t: R_world_camera
        transposed (float32 3x3), origin: the camera position."""
        points = np.take(self.offset, index, axis=0) @ rotation_t
        points += origin
        return points


@functools.lru_cache(maxsize=8)
def ray_samples(
    intrinsics: Intrinsics,
    shape: tuple[int, int],
    base: int,
    depths: tuple[float, ...],
    strides: tuple[int, ...],
) -> RaySamples:
    """The samples of every ray of the base grid (shape, each pixel standing for base x base
    pixels of the image) at each depth, the rays at depth depths[i] thinned to every strides[i]-th
    of the grid in both directions (as subsample does). Built once per camera: a frame then only
    selects samples and rotates them, with no loop over depths."""
    fx, fy, cx, cy = (np.float32(v) for v in intrinsics)
    height, width = shape
    depth = np.asarray(depths, dtype=np.float32)
    stride = np.asarray(strides, dtype=np.int64)
    pixels, sample_depths, offsets = [], [], []
    for s in np.unique(stride):
        t = depth[stride == s]
        rows = np.arange(int(s) // 2, height, int(s))
        cols = np.arange(int(s) // 2, width, int(s))
        # The image pixel at the centre of each base cell, as subsample(image, base) picks it.
        first = np.float32(base // 2)
        x = (first + np.float32(base) * cols.astype(np.float32) - cx) / fx
        y = (first + np.float32(base) * rows.astype(np.float32) - cy) / fy
        ray = np.empty((len(rows), len(cols), 3), dtype=np.float32)
        ray[..., 0], ray[..., 1], ray[..., 2] = x[None, :], y[:, None], 1.0
        ray = ray.reshape(-1, 3)
        pixel = (rows[:, None] * width + cols[None, :]).reshape(-1)
        pixels.append(np.repeat(pixel, len(t)))
        sample_depths.append(np.tile(t, len(pixel)))
        offsets.append((ray[:, None, :] * t[None, :, None]).reshape(-1, 3))
    samples = RaySamples(
        pixel=np.concatenate(pixels).astype(np.intp),
        depth=np.concatenate(sample_depths),
        offset=np.concatenate(offsets),
    )
    for array in (samples.pixel, samples.depth, samples.offset):
        array.flags.writeable = False
    return samples
