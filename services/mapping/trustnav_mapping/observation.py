"""One frame's evidence for the fused map: depth hits, the paper's virtual obstacles, free space.

Reliability stages (paper, "Reliability cost"): pixels with M <= tau_h are back-projected along
their rays at every virtual depth and join the depth points as hard obstacles; tau_h < M <= tau_s
go to the soft layer the same way; only pixels with M > tau_s (or every pixel when no map is
given) may carve free space, so an unreliable reading never clears an obstacle. By default
(virtual_start="plane") a region's virtual points fill a slab about the plane of the surface
around it (plane_slabs) or about a glossy floor (floor_reflection_slabs), and elsewhere begin
shortly before that surface (virtual_start_depths) rather than at the camera, and end shortly
past the pixel's own reading (reading_ends). Only a slab places its points; the other rules say
where something may lie along a ray, and their points are guesses (Observation.hard_guess) that
free space seen through reliable pixels overrules in the fused map.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import NamedTuple

import cv2
import numpy as np

from trustnav_mapping.config import MappingConfig
from trustnav_mapping.projection import (
    Intrinsics,
    backproject,
    check_intrinsics,
    check_pose,
    grid_coordinates,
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
    #: bool (N,) per virtual point: a guess, placed by a rule that says only that something may lie
    #: along its ray (the border and near rules), not by a slab about a seen plane; free space
    #: seen through reliable pixels overrules it (FusedMap.integrate). None = none are
    hard_guess: np.ndarray | None = None
    soft_guess: np.ndarray | None = None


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
    to_world = camera_to_world_rows(T)
    virtual_hard = virtual_soft = free = np.zeros((0, 3), dtype=np.float32)
    hard_guess = soft_guess = np.zeros(0, dtype=bool)
    if m is not None:
        code = np.take(
            (hard.view(np.uint8) | (soft.view(np.uint8) << 1)).reshape(-1), samples.pixel
        )
        virtual = np.flatnonzero(code)
        is_guess = np.ones(len(virtual), dtype=bool)
        if config.virtual_start != "near":
            ranges = virtual_depth_ranges(
                config, d, intrinsics, base, hard | soft, reliable & finite, T
            )
            # Samples before their region's surface (or past its slab) are no evidence.
            pixel = np.take(samples.pixel, virtual)
            sample_depth = np.take(samples.depth, virtual)
            keep = sample_depth >= np.take(ranges.start.reshape(-1), pixel)
            if ranges.end is not None:
                keep &= sample_depth <= np.take(ranges.end.reshape(-1), pixel)
            virtual = virtual[keep]
            if ranges.slab is not None:
                is_guess = ~np.take(ranges.slab.reshape(-1), pixel[keep])
            else:
                is_guess = is_guess[keep]
        kind = np.take(code, virtual)
        virtual_hard = samples.points(virtual[kind == 1], to_world)
        virtual_soft = samples.points(virtual[kind == 2], to_world)
        hard_guess, soft_guess = is_guess[kind == 1], is_guess[kind == 2]
    if clear_free_space:
        # Carve up to a margin short of the surface, or to far_m for longer readings.
        limit = np.minimum(d - np.float32(config.surface_margin_m), np.float32(config.far_m))
        limit[~(reliable & finite)] = -np.inf
        carved = samples.depth <= np.take(limit.reshape(-1), samples.pixel)
        free = samples.points(np.flatnonzero(carved), to_world)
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
        hard_guess=hard_guess,
        soft_guess=soft_guess,
    )


class VirtualRanges(NamedTuple):
    """Where each pixel's virtual points lie along its ray, on the base grid: between the
    z-depths start and end [m] (float32 (h, w); end None: far_m everywhere); slab bool (h, w)
    where a slab about a seen plane or the floor places them (None: nowhere), elsewhere the
    points are guesses."""

    start: np.ndarray
    end: np.ndarray | None
    slab: np.ndarray | None


def virtual_depth_ranges(
    config: MappingConfig,
    depth: np.ndarray,
    intrinsics: Intrinsics,
    base: int,
    unreliable: np.ndarray,
    trusted: np.ndarray,
    T_world_camera: np.ndarray | None = None,
) -> VirtualRanges:
    """Where each pixel's virtual points lie on the base grid (depth = subsample(image, base)).
    'border': from virtual_start_depths to reading_ends. 'plane': floor_slabs where a glossy
    floor is seen, else plane_slabs where a region's ring is one plane, else 'border'.
    T_world_camera: the camera pose (None: no floor rule).

    The region rules (labels, rings, plane fits, the floor test) decide what each region is (its
    surface depth, its plane, whether a pixel looks at the floor); each pixel's slab is then
    placed along its own ray. With config.region_cell_px above the base grid's pixel size they
    run on cells that many image pixels wide, a cell unreliable when any of its pixels is (a
    thin region is not lost) and trusted when the pixel it reads its depth from is, and their
    decisions are spread back over the base grid."""
    factor = max(1, config.region_cell_px // base)
    cell_depth = subsample(depth, factor)
    cell_unreliable = _block_any(unreliable, factor)
    cell_trusted = subsample(trusted, factor)
    regions = unreliable_regions(cell_unreliable, cell_trusted, config.virtual_border_px)
    start = virtual_start_depths(
        cell_depth,
        cell_unreliable,
        cell_trusted,
        config.near_m,
        config.virtual_margin_m,
        config.virtual_border_px,
        regions=regions,
    )

    def spread(cells: np.ndarray) -> np.ndarray:
        if factor == 1:
            return cells
        return np.repeat(np.repeat(cells, factor, axis=0), factor, axis=1)[
            : depth.shape[0], : depth.shape[1]
        ]

    start = spread(start)
    if regions.count == 0:
        return VirtualRanges(start, None, None)
    reading_end = reading_ends(config, depth)
    if config.virtual_start != "plane":
        return VirtualRanges(start, reading_end, None)
    rays = _GridRays.of_grid(intrinsics, depth.shape, base)
    planes = region_planes(config, cell_depth, rays.subsample(factor), regions)
    slab_start, slab_end = plane_slabs(
        config, rays, spread(regions.labels), planes, regions.inside if factor == 1 else None
    )
    if config.floor_z_m is not None and T_world_camera is not None:
        height, rise = _floor_geometry(config, rays, np.asarray(T_world_camera))
        on_floor = spread(
            floor_reflection_pixels(
                config,
                cell_depth,
                height,
                subsample(rise, factor),  # the cells' rays are those of the pixels they keep
                cell_unreliable,
                cell_trusted,
            )
        )
        floor_start, floor_end = floor_slabs(config, height, rise, on_floor)
        on_floor = np.isfinite(floor_start)
        slab_start = np.where(on_floor, floor_start, slab_start)
        slab_end = np.where(on_floor, floor_end, slab_end)
    fitted = np.isfinite(slab_start)
    end = np.where(fitted, slab_end, np.float32(np.inf) if reading_end is None else reading_end)
    return VirtualRanges(np.where(fitted, slab_start, start), end, fitted)


def reading_ends(config: MappingConfig, depth: np.ndarray) -> np.ndarray | None:
    """float32 (h, w): where the virtual points of a pixel no slab bounds end, config.virtual_end
    'reading': plane_thickness_m plus the stereo tolerance past the pixel's own reading, inf where
    it has none; None for 'far' (far_m everywhere).

    The optics that fool a depth sensor read farther than the surface that fools it: glass shows
    what lies behind it, a mirror or a glossy floor a reflection, whose path is longer than the
    way to the surface. Past its reading a ray carries no evidence of an obstacle. The risk it
    takes: a reading nearer than the surface (a stereo mismatch on glare or on a glossy floor;
    2 % of the unreliable pixels with a reading in the hand-written scenes, 0.4 % of those on
    glass) ends the ray short of it."""
    if config.virtual_end == "far":
        return None
    with np.errstate(invalid="ignore"):
        end = depth + _surface_tolerance(config, depth) + np.float32(config.plane_thickness_m)
        end[~(depth > 0)] = np.inf  # NaN too: no reading, no bound
    return end.astype(np.float32, copy=False)


def _block_any(mask: np.ndarray, factor: int) -> np.ndarray:
    """bool (ceil(h / f), ceil(w / f)): whether any pixel of each f x f block is set."""
    if factor == 1:
        return mask
    h, w = mask.shape
    padded = np.zeros((-(-h // factor) * factor, -(-w // factor) * factor), dtype=bool)
    padded[:h, :w] = mask
    blocks = padded.reshape(padded.shape[0] // factor, factor, padded.shape[1] // factor, factor)
    return blocks.any(axis=(1, 3))


def _floor_geometry(
    config: MappingConfig, rays: _GridRays, T_world_camera: np.ndarray
) -> tuple[np.float32, np.ndarray]:
    """(height of the camera above the floor [m], rise (h, w): world z per metre of z-depth along
    each pixel's ray). Separable: x depends on the column only, y on the row only (a ray per
    pixel costs several times more)."""
    height = np.float32(float(T_world_camera[2, 3]) - config.floor_z_m)
    up = T_world_camera[2, :3].astype(np.float32)
    rise = (rays.yn * up[1])[:, None] + (rays.xn * up[0])[None, :] + up[2]
    return height, rise


def floor_reflection_pixels(
    config: MappingConfig,
    depth: np.ndarray,
    height: np.float32,
    rise: np.ndarray,
    unreliable: np.ndarray,
    trusted: np.ndarray,
) -> np.ndarray:
    """bool (h, w): the unreliable pixels that look at a glossy floor. height, rise: the camera's
    height above the floor and each pixel's ray's rise (_floor_geometry).

    Nothing real lies below the floor (world z = config.floor_z_m). An unreliable pixel that
    reads the floor itself or a point below it (a glossy floor reads one or the other: the
    surface, or the reflection of what stands on it) looked at the floor, so it gets the slab about
    the floor (floor_slabs) instead of a wedge of virtual obstacles over the air in front of it;
    but only where its image column's unreliable run ends, further up, at trusted floor. In a
    column where the run continues into pixels that read above the floor (the upper part of a
    pane standing on the glossy floor, seen through), the floor may have been seen through that
    pane, and the pixel keeps its region's rule. The risk it takes: a transparent object lower
    than the camera, on the floor, with floor visible behind it, is missed."""
    chosen = np.zeros(depth.shape, dtype=bool)
    if height <= config.near_m or not unreliable.any():
        return chosen
    h, w = depth.shape
    # Only rows with a descending ray can see the floor; a pixel above them reads no floor.
    descending = rise < -1e-3
    first = int(np.argmax(descending.any(axis=1)))
    if not descending[first].any():
        return chosen
    rise, d = rise[first:], depth[first:]
    with np.errstate(invalid="ignore"):
        drop = np.where(descending[first:], -rise, np.float32(np.nan))
        below = d * drop - height  # how far below the floor the reading lies [m]
        tolerance = _surface_tolerance(config, d)
        at_floor = unreliable[first:] & (below >= -tolerance)
        floor = trusted[first:] & (np.abs(below) <= tolerance)
    # Per column, the first pixel above each one (rows grow downwards) not reading the floor.
    row = np.broadcast_to(np.arange(h - first)[:, None], at_floor.shape)
    last = np.maximum.accumulate(np.where(at_floor, -1, row), axis=0)
    above = np.vstack([np.full((1, w), -1), last[:-1]])
    ends_on_floor = (above >= 0) & floor[np.maximum(above, 0), np.arange(w)[None, :]]
    # Between that pixel and this one every pixel reads the floor, by construction.
    chosen[first:] = at_floor & ends_on_floor
    return chosen


def floor_slabs(
    config: MappingConfig, height: np.float32, rise: np.ndarray, chosen: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(start, end) float32 (h, w) z-depths [m] of the floor slab (plane_margin_m above the floor
    to plane_thickness_m below it) along the rays of the ``chosen`` pixels
    (floor_reflection_pixels) that descend, NaN elsewhere; height, rise: _floor_geometry."""
    start = np.full(chosen.shape, np.nan, dtype=np.float32)
    end = np.full(chosen.shape, np.nan, dtype=np.float32)
    rows, cols = np.nonzero(chosen & (rise < -1e-3))
    drop = -rise[rows, cols]
    start[rows, cols] = np.maximum((height - config.plane_margin_m) / drop, config.near_m)
    end[rows, cols] = (height + config.plane_thickness_m) / drop
    return start, end


@dataclass(frozen=True)
class _GridRays:
    """Camera-frame rays (z = 1) of the pixels of a grid, by column (xn = x / z) and row
    (yn = y / z)."""

    xn: np.ndarray
    yn: np.ndarray

    @classmethod
    def of_grid(cls, intrinsics: Intrinsics, grid_shape: tuple[int, int], base: int) -> _GridRays:
        """The rays of the grid subsample(image, base) keeps (grid_coordinates)."""
        return cls(*grid_coordinates(intrinsics, grid_shape, base))

    def subsample(self, factor: int) -> _GridRays:
        """The rays of the pixels subsample(grid, factor) keeps."""
        if factor == 1:
            return self
        o = factor // 2
        return _GridRays(self.xn[o::factor], self.yn[o::factor])

    def __call__(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        rays = np.ones((len(rows), 3), dtype=np.float32)
        rays[:, 0] = self.xn[cols]
        rays[:, 1] = self.yn[rows]
        return rays


def _surface_tolerance(config: MappingConfig, depth: np.ndarray) -> np.ndarray:
    """How far [m] a reading at ``depth`` may lie off a surface and still be on it (stereo error
    grows with depth squared)."""
    return config.plane_tolerance_m + config.plane_tolerance_per_m2 * depth * depth


@dataclass(frozen=True)
class Regions:
    """The 8-connected regions of unreliable pixels and the trusted ring around each.

    labels: int32 (h, w), 0 outside, 1..count inside, numbered in raster order of their first
    pixel; ring: bool (h, w) trusted pixels outside every region within border_px of one;
    around: int32 (h, w) the (highest-numbered) region within border_px of each pixel, 0 if none."""

    labels: np.ndarray
    count: int
    ring: np.ndarray
    around: np.ndarray

    @functools.cached_property
    def inside(self) -> np.ndarray:
        """Flat indices (raster order) of the pixels inside a region."""
        return np.flatnonzero(self.labels)

    @functools.cached_property
    def ring_pixels(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rows, cols, region) of the ring's pixels, in raster order."""
        rows, cols = np.nonzero(self.ring)
        return rows, cols, self.around[rows, cols]


def unreliable_regions(unreliable: np.ndarray, trusted: np.ndarray, border_px: int) -> Regions:
    """Label the unreliable regions and find the ring of trusted pixels around each.

    OpenCV's labelling (SAUF, which numbers regions in raster order as scipy.ndimage.label does)
    and dilation cost a sixth of scipy's label and maximum filter at 320x240 (0.12 against
    0.73 ms on dev-2c)."""
    mask = np.ascontiguousarray(unreliable, dtype=bool).view(np.uint8)
    count, labels = cv2.connectedComponentsWithAlgorithm(mask, 8, cv2.CV_32S, cv2.CCL_SAUF)
    count -= 1  # OpenCV counts the background as a label
    if count == 0:
        return Regions(labels, 0, np.zeros(unreliable.shape, dtype=bool), labels)
    # The highest label within border_px: a dilation (exact in uint16, or float32 up to 2**24).
    work = np.uint16 if count < 2**16 else np.float32
    kernel = np.ones((2 * border_px + 1, 2 * border_px + 1), dtype=np.uint8)
    around = cv2.dilate(
        labels.astype(work), kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0
    ).astype(np.int32)
    ring = trusted & (labels == 0) & (around > 0)
    return Regions(labels, int(count), ring, around)


Plane = tuple[np.ndarray, float]


def region_planes(
    config: MappingConfig, depth: np.ndarray, rays: _GridRays, regions: Regions
) -> list[Plane | None]:
    """The plane of each region's ring of trusted depth (fit_plane), by label (index 0 unused);
    None where the ring is not one plane. rays: the pixels' camera-frame rays."""
    ring_rows, ring_cols, ring_label = regions.ring_pixels
    ring_depth = depth[ring_rows, ring_cols].astype(np.float32)
    ring_points = rays(ring_rows, ring_cols) * ring_depth[:, None]
    tolerance = _surface_tolerance(config, ring_depth)
    planes: list[Plane | None] = [None]
    for members in _groups(ring_label, regions.count)[1:]:
        planes.append(
            fit_plane(
                ring_points[members],
                tolerance[members],
                config.plane_min_inliers,
                config.plane_min_spread_m,
            )
        )
    return planes


def plane_slabs(
    config: MappingConfig,
    rays: _GridRays,
    labels: np.ndarray,
    planes: list[Plane | None],
    inside: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(start, end) float32 (h, w) z-depths [m] of each region pixel's slab, NaN where none.

    A pane, a mirror, a glossy floor or a glare patch lies in the plane of the surface around it:
    the wall that holds a window, the frame of a mirror, the floor itself. Where a region's ring
    of trusted depth is one plane (region_planes), the region's virtual points fill the slab from
    plane_margin_m in front of that plane to plane_thickness_m behind it, measured along its
    normal: bounded in space, so a glossy floor does not fill the air above it and the space
    behind a window is not walled off to far_m. labels: each pixel's region (0: none); rays:
    the pixels' camera-frame rays. Regions whose ring is not one plane, or pixels whose ray meets
    the plane behind the camera or before near_m, get NaN (the caller keeps its other rule).
    inside: np.flatnonzero(labels), when the caller has it already."""
    start = np.full(labels.shape, np.nan, dtype=np.float32)
    end = np.full(labels.shape, np.nan, dtype=np.float32)
    flat = labels.reshape(-1)
    inside = np.flatnonzero(flat) if inside is None else inside
    groups = _groups(flat[inside], len(planes) - 1)
    width = labels.shape[1]
    for label, plane in enumerate(planes):
        if plane is None:
            continue
        normal, offset = plane
        pixel = inside[groups[label]]
        # d(normal distance)/d(z-depth) along each pixel's ray, < 0 towards the plane
        slope = rays(*np.divmod(pixel, width)) @ normal
        with np.errstate(divide="ignore", invalid="ignore"):
            t = offset / slope
        ok = (slope < -1e-6) & (t > config.near_m) & (t <= config.max_depth_m)
        pixel, slope, t = pixel[ok], slope[ok], t[ok]
        start.reshape(-1)[pixel] = np.maximum(t + config.plane_margin_m / slope, config.near_m)
        end.reshape(-1)[pixel] = t - config.plane_thickness_m / slope
    return start, end


def _groups(labels: np.ndarray, count: int) -> list[np.ndarray]:
    """Indices into ``labels`` of each label 0..count (one stable sort instead of count scans)."""
    order = np.argsort(labels, kind="stable")
    bounds = np.searchsorted(labels[order], np.arange(count + 2))
    return [order[bounds[i] : bounds[i + 1]] for i in range(count + 1)]


#: fewest ring points a plane is fitted to
MIN_PLANE_POINTS = 12


def fit_plane(
    points: np.ndarray, tolerance: np.ndarray, min_inliers: float, min_spread_m: float
) -> tuple[np.ndarray, float] | None:
    """The plane through a ring of camera-frame points, or None when they do not make one.

    Least squares, refitted on the points within ``tolerance`` (per point [m]) of it until the
    set settles. None when fewer than min_inliers of the points lie on it, when the inliers
    spread less than min_spread_m (standard deviation) along either axis of the plane (a line
    of points fixes no plane), or when it passes within a millimetre of the camera. Returns
    (unit normal, offset) with normal . x = offset < 0: the camera is on the positive side."""
    if len(points) < MIN_PLANE_POINTS:
        return None
    points = np.asarray(points, dtype=np.float64)
    inlier = np.ones(len(points), dtype=bool)
    for _ in range(4):
        chosen = points[inlier]
        if len(chosen) < MIN_PLANE_POINTS:
            return None
        centroid = chosen.mean(axis=0)
        centred = chosen - centroid
        # The scatter matrix's eigenvectors are the SVD's axes (its eigenvalues the squared
        # singular values, ascending): a 3x3 problem instead of an SVD of every point.
        eigenvalues, axes = np.linalg.eigh(centred.T @ centred)
        normal = axes[:, 0]
        settled = np.abs((points - centroid) @ normal) <= tolerance
        if np.array_equal(settled, inlier):
            break
        inlier = settled
    if inlier.mean() < min_inliers:
        return None
    if np.sqrt(max(float(eigenvalues[1]), 0.0) / len(chosen)) < min_spread_m:
        return None
    offset = float(normal @ centroid)
    if offset > 0:
        normal, offset = -normal, -offset
    if offset > -1e-3:
        return None
    return normal.astype(np.float32), offset


def virtual_start_depths(
    depth: np.ndarray,
    unreliable: np.ndarray,
    trusted: np.ndarray,
    near_m: float,
    margin_m: float,
    border_px: int,
    regions: Regions | None = None,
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
    outside the regions keep the whole ray from near_m, as the paper places them. regions:
    unreliable_regions(unreliable, trusted, border_px), when the caller has it already."""
    near = np.float32(near_m)
    regions = regions or unreliable_regions(unreliable, trusted, border_px)
    labels, n = regions.labels, regions.count
    if n == 0:
        return np.full(depth.shape, near)
    ring_rows, ring_cols, ring_label = regions.ring_pixels
    ring_depth = depth[ring_rows, ring_cols].astype(np.float32)
    region = np.full(n + 1, np.inf, dtype=np.float32)
    np.minimum.at(region, ring_label, ring_depth)
    width = depth.shape[1]
    column = np.full((n + 1, width), np.inf, dtype=np.float32)
    np.minimum.at(column, (ring_label, ring_cols), ring_depth)
    inside = regions.inside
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
    ``offset[j, :3]`` in the camera frame [m]. Read-only: cached and shared between frames."""

    pixel: np.ndarray  # intp (N,)
    depth: np.ndarray  # float32 (N,)
    #: float32 (N, 4): homogeneous (x, y, z, 1), so that one product rotates and translates (adding
    #: the origin to rows of three afterwards cost more than the product itself)
    offset: np.ndarray

    def points(self, index: np.ndarray, camera_to_world: np.ndarray) -> np.ndarray:
        """World points float32 (n, 3) of the samples ``index``; camera_to_world: float32 (4, 3),
        R_world_camera transposed over the camera position (camera_to_world_rows)."""
        return np.take(self.offset, index, axis=0) @ camera_to_world


def camera_to_world_rows(T_world_camera: np.ndarray) -> np.ndarray:
    """float32 (4, 3) [R^T; t] of a 4x4 pose: homogeneous camera-frame rows times it are world
    points."""
    T = np.asarray(T_world_camera)
    return np.ascontiguousarray(np.vstack([T[:3, :3].T, T[:3, 3]]), dtype=np.float32)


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
    height, width = shape
    # The image pixel at the centre of each base cell, as subsample(image, base) picks it.
    xn, yn = grid_coordinates(intrinsics, shape, base)
    depth = np.asarray(depths, dtype=np.float32)
    stride = np.asarray(strides, dtype=np.int64)
    pixels, sample_depths, offsets = [], [], []
    for s in np.unique(stride):
        t = depth[stride == s]
        rows = np.arange(int(s) // 2, height, int(s))
        cols = np.arange(int(s) // 2, width, int(s))
        ray = np.empty((len(rows), len(cols), 3), dtype=np.float32)
        ray[..., 0], ray[..., 1], ray[..., 2] = xn[cols][None, :], yn[rows][:, None], 1.0
        ray = ray.reshape(-1, 3)
        pixel = (rows[:, None] * width + cols[None, :]).reshape(-1)
        pixels.append(np.repeat(pixel, len(t)))
        sample_depths.append(np.tile(t, len(pixel)))
        offset = np.ones((len(pixel), len(t), 4), dtype=np.float32)
        offset[..., :3] = ray[:, None, :] * t[None, :, None]
        offsets.append(offset.reshape(-1, 4))
    samples = RaySamples(
        pixel=np.concatenate(pixels).astype(np.intp),
        depth=np.concatenate(sample_depths),
        offset=np.concatenate(offsets),
    )
    for array in (samples.pixel, samples.depth, samples.offset):
        array.flags.writeable = False
    return samples
