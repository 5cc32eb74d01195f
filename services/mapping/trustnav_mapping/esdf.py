"""Signed distance fields of the local grid (hard and soft layers) and queries into them.

One multi-label Euclidean distance transform (the `edt` package) per layer gives both signs at
once; trilinear interpolation answers distance and its gradient at arbitrary points.
"""

from __future__ import annotations

from dataclasses import dataclass

import edt
import numpy as np


def signed_distance(
    occupied: np.ndarray, resolution_m: float, truncation_m: float, threads: int = 1
) -> np.ndarray:
    """Signed distance [m] of each voxel centre to the obstacle surface, clipped to +-truncation_m.

    occupied: bool (nx, ny, nz). Free voxels get the distance to the nearest occupied voxel centre
    (a surface reading lies somewhere inside its voxel, on average at the centre); occupied voxels
    get minus (distance to the nearest free voxel centre - one voxel), so a one-voxel shell reads 0
    and the distance is negative deeper inside. Unknown space counts as free. Returns float32.
    """
    occ = np.ascontiguousarray(occupied, dtype=bool)
    if not occ.any():
        return np.full(occ.shape, truncation_m, dtype=np.float32)
    if occ.all():
        return np.full(occ.shape, -truncation_m, dtype=np.float32)
    # Voxels further than the truncation from every occupied voxel read +truncation whatever
    # the transform says, so it runs only on the occupied bounding box grown by that distance
    # (and the inside distances are unchanged: the margin is free and nearer than anything beyond).
    margin = int(np.ceil(truncation_m / resolution_m))
    # Two passes over the grid (x, then y and z from one (ny, nz) projection), not three.
    across = occ.any(axis=0)
    hits = (occ.reshape(occ.shape[0], -1).any(axis=1), across.any(axis=1), across.any(axis=0))
    box = []
    for axis, hit in enumerate(hits):
        index = np.flatnonzero(hit)
        box.append(slice(max(0, index[0] - margin), min(occ.shape[axis], index[-1] + 1 + margin)))
    sdf = np.full(occ.shape, truncation_m, dtype=np.float32)
    sdf[tuple(box)] = _signed_distance(occ[tuple(box)], resolution_m, truncation_m, threads)
    return sdf


def _signed_distance(
    occ: np.ndarray, resolution_m: float, truncation_m: float, threads: int
) -> np.ndarray:
    # Multi-label EDT: every voxel gets the distance to the nearest voxel of the other label, i.e.
    # the outside and the inside transform in one pass (about as fast as one binary transform).
    labels = np.ascontiguousarray(occ).view(np.uint8) + np.uint8(1)
    dist = edt.edt(
        labels, anisotropy=(resolution_m,) * 3, black_border=False, parallel=threads
    ).astype(np.float32, copy=False)
    np.subtract(np.float32(resolution_m), dist, out=dist, where=occ)
    return np.clip(dist, -truncation_m, truncation_m, out=dist)


@dataclass(frozen=True)
class LocalEsdf:
    """The local grid around the vehicle.

    hard, soft: float32 (nx, ny, nz) signed distance [m] (negative inside, clipped at
    truncation_m); observed: bool (nx, ny, nz) seen and not yet forgotten. origin: world position
    [m] of voxel (0, 0, 0)'s centre; index order [ix, iy, iz] along world x, y, z.
    """

    hard: np.ndarray
    soft: np.ndarray
    observed: np.ndarray
    origin: np.ndarray
    resolution_m: float
    truncation_m: float
    stamp_ns: int
    used_reliability: bool

    def query(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Distance and gradient of both layers at float (N, 3) world points [m].

        Returns (hard (N,), soft (N,), hard_gradient (N, 3), soft_gradient (N, 3)), float32, by
        trilinear interpolation (the gradient is that of the interpolant). Points outside the grid
        read NaN (distance and gradient): nothing is known there."""
        hard, hard_gradient = _trilinear(self, self.hard, points)
        soft, soft_gradient = _trilinear(self, self.soft, points)
        return hard, soft, hard_gradient, soft_gradient


def _trilinear(
    esdf: LocalEsdf, grid: np.ndarray, points: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    n = len(p)
    value = np.full(n, np.nan, dtype=np.float32)
    gradient = np.full((n, 3), np.nan, dtype=np.float32)
    shape = np.array(grid.shape)
    x = (p - esdf.origin) / esdf.resolution_m
    inside = np.all(np.isfinite(x), axis=1) & np.all((x >= 0) & (x <= shape - 1), axis=1)
    if not inside.any():
        return value, gradient
    x = x[inside]
    i0 = np.minimum(np.floor(x).astype(np.int64), shape - 2)
    f = x - i0
    g = grid.astype(np.float32, copy=False)
    corners = np.empty((len(x), 2, 2, 2), dtype=np.float64)
    for a in (0, 1):
        for b in (0, 1):
            for c in (0, 1):
                corners[:, a, b, c] = g[i0[:, 0] + a, i0[:, 1] + b, i0[:, 2] + c]
    fx, fy, fz = f[:, 0, None, None], f[:, 1, None], f[:, 2]
    cx = corners[:, 0] * (1 - fx) + corners[:, 1] * fx  # (n, 2, 2) over (y, z)
    cxy = cx[:, 0] * (1 - fy) + cx[:, 1] * fy  # (n, 2) over z
    value[inside] = cxy[:, 0] * (1 - fz) + cxy[:, 1] * fz
    dz = cxy[:, 1] - cxy[:, 0]
    dcx_dy = cx[:, 1] - cx[:, 0]  # (n, 2) over z
    dy = dcx_dy[:, 0] * (1 - fz) + dcx_dy[:, 1] * fz
    dxc = corners[:, 1] - corners[:, 0]  # (n, 2, 2)
    dxy = dxc[:, 0] * (1 - fy) + dxc[:, 1] * fy
    dx = dxy[:, 0] * (1 - fz) + dxy[:, 1] * fz
    gradient[inside] = np.stack([dx, dy, dz], axis=1) / esdf.resolution_m
    return value, gradient
