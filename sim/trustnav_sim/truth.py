"""The true signed distance of a scene, in which glass and mirrors are as solid as concrete.

Exact box distances (no voxel error) for metrics and the expert planner; queries are grouped by
space so each group only measures the boxes that can be nearest, and grids are evaluated block by
block with each box's distance separated into its xy and z parts."""

import logging

import numpy as np

from trustnav_sim.scene import Scene

logger = logging.getLogger(__name__)

_CHUNK_ELEMENTS = 1 << 21  # points x boxes per vectorised step, to bound memory


def _as_points(points: np.ndarray) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {p.shape}")
    if not np.isfinite(p).all():
        raise ValueError("points must be finite")
    return p


class TrueDistanceField:
    """Signed distance [m] to the nearest solid: any box, or the room's floor, ceiling and walls.

    Positive in free space, negative inside solids (and outside the room). ``cell_m`` is the size
    of the spatial groups queries are split into; it changes speed, never the result."""

    def __init__(self, scene: Scene, cell_m: float = 1.0) -> None:
        if cell_m <= 0:
            raise ValueError(f"cell_m must be positive, got {cell_m}")
        self.scene = scene
        self.cell_m = float(cell_m)
        n = len(scene.boxes)
        self._center = np.array([b.center for b in scene.boxes], dtype=np.float64).reshape(n, 3)
        self._half = np.array([b.size for b in scene.boxes], dtype=np.float64).reshape(n, 3) / 2
        yaw = np.array([b.yaw for b in scene.boxes], dtype=np.float64)
        self._cos, self._sin = np.cos(yaw), np.sin(yaw)
        ext = np.stack(
            [
                np.abs(self._cos) * self._half[:, 0] + np.abs(self._sin) * self._half[:, 1],
                np.abs(self._sin) * self._half[:, 0] + np.abs(self._cos) * self._half[:, 1],
                self._half[:, 2],
            ],
            axis=1,
        ).reshape(n, 3)
        self._aabb_lo, self._aabb_hi = self._center - ext, self._center + ext
        lo, hi = scene.bounds_array
        self._room_center, self._room_half = (lo + hi) / 2, (hi - lo) / 2
        self._room_lo = lo

    def _room(self, p: np.ndarray) -> np.ndarray:
        q = np.abs(p - self._room_center) - self._room_half
        return -(np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0))

    def _boxes(self, p: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """Minimum box SDF over boxes ``idx`` at points p (n, 3); +inf when idx is empty."""
        out = np.full(len(p), np.inf)
        if len(idx) == 0:
            return out
        step = max(1, _CHUNK_ELEMENTS // len(idx))
        c, s, h, ctr = self._cos[idx], self._sin[idx], self._half[idx], self._center[idx]
        for a in range(0, len(p), step):
            d = p[a : a + step, None, :] - ctr[None]
            q = np.empty_like(d)
            q[..., 0] = np.abs(c * d[..., 0] + s * d[..., 1]) - h[:, 0]
            q[..., 1] = np.abs(-s * d[..., 0] + c * d[..., 1]) - h[:, 1]
            q[..., 2] = np.abs(d[..., 2]) - h[:, 2]
            sdf = np.sqrt((np.maximum(q, 0.0) ** 2).sum(-1)) + np.minimum(q.max(-1), 0.0)
            out[a : a + step] = sdf.min(axis=1)
        return out

    def _near(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """Indices of the boxes that can be nearest to some point of the region [lo, hi] (3,)."""
        centre = (lo + hi)[None] / 2
        radius = float(np.linalg.norm(hi - lo) / 2)
        all_boxes = np.arange(len(self._center))
        upper = min(self._room(centre)[0], self._boxes(centre, all_boxes)[0]) + radius
        gap = np.maximum(np.maximum(self._aabb_lo - hi, lo - self._aabb_hi), 0.0)
        # A box can only be nearest if its bounding-box gap is within the upper bound; boxes that
        # overlap the region (gap 0) stay whenever the bound is negative.
        return np.flatnonzero(np.linalg.norm(gap, axis=1) <= max(upper, 0.0) + 1e-6)

    def _group(self, p: np.ndarray) -> np.ndarray:
        near = self._near(p.min(axis=0), p.max(axis=0))
        return np.minimum(self._room(p), self._boxes(p, near))

    def _block(self, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Signed distance float64 (nx, ny, nz) on the grid x (nx,) by y (ny,) by z (nz,): the
        same formulas as ``_room`` and ``_boxes``, with each box's rotated xy offsets computed
        once per (x, y) column and its z offsets once per z."""
        lo = np.array([x[0], y[0], z[0]])
        hi = np.array([x[-1], y[-1], z[-1]])
        rq = [
            np.abs(a - c) - h
            for a, c, h in zip((x, y, z), self._room_center, self._room_half, strict=True)
        ]
        out = -_separable_box(rq[0][None, :, None], rq[1][None, None, :], rq[2][None])[0]
        near = self._near(lo, hi)
        if len(near):
            c, s = self._cos[near, None, None], self._sin[near, None, None]
            ctr, h = self._center[near], self._half[near]
            dx = x[None, :, None] - ctr[:, 0, None, None]
            dy = y[None, None, :] - ctr[:, 1, None, None]
            qx = np.abs(c * dx + s * dy) - h[:, 0, None, None]
            qy = np.abs(-s * dx + c * dy) - h[:, 1, None, None]
            qz = np.abs(z[None] - ctr[:, 2, None]) - h[:, 2, None]
            np.minimum(out, _separable_box(qx, qy, qz).min(axis=0), out=out)
        return out

    def distance(self, points: np.ndarray) -> np.ndarray:
        """points float (N, 3) world [m] -> float32 (N,) signed distance [m], negative inside."""
        p = _as_points(points)
        out = np.empty(len(p), dtype=np.float64)
        if len(p) == 0:
            return out.astype(np.float32)
        cells = np.floor((p - self._room_lo) / self.cell_m).astype(np.int64)
        _, inverse = np.unique(cells, axis=0, return_inverse=True)
        inverse = inverse.reshape(-1)
        order = np.argsort(inverse, kind="stable")
        splits = np.flatnonzero(np.diff(inverse[order])) + 1
        for members in np.split(order, splits):
            out[members] = self._group(p[members])
        return out.astype(np.float32)

    def gradient(self, points: np.ndarray, eps: float = 1e-3) -> np.ndarray:
        """float (N, 3) -> float32 (N, 3): unit direction of increasing distance (central
        differences of ``distance`` with step ``eps`` [m]; zero where the field is flat)."""
        p = _as_points(points)
        offsets = np.concatenate([np.eye(3), -np.eye(3)]) * eps
        probes = (p[:, None, :] + offsets[None]).reshape(-1, 3)
        d = self.distance(probes).astype(np.float64).reshape(len(p), 6)
        g = (d[:, :3] - d[:, 3:]) / (2 * eps)
        norm = np.linalg.norm(g, axis=1, keepdims=True)
        return np.where(norm > 1e-9, g / np.maximum(norm, 1e-9), 0.0).astype(np.float32)

    def grid(self, origin, resolution: float, shape) -> np.ndarray:
        """Signed distance at voxel centres origin + [ix, iy, iz] * resolution [m], exactly as
        ``distance`` gives it at those points (blocks of about cell_m on a side).

        Returns float32 (nx, ny, nz), index order along world x, y, z."""
        if resolution <= 0:
            raise ValueError(f"resolution must be positive, got {resolution}")
        nx, ny, nz = (int(n) for n in shape)
        if min(nx, ny, nz) <= 0:
            raise ValueError(f"shape must be three positive ints, got {tuple(shape)}")
        o = np.asarray(origin, dtype=np.float64).reshape(3)
        if not np.isfinite(o).all():
            raise ValueError(f"origin must be finite, got {o}")
        axes = [o[i] + np.arange(n) * resolution for i, n in enumerate((nx, ny, nz))]
        step = max(2, round(self.cell_m / resolution))
        out = np.empty((nx, ny, nz), dtype=np.float32)
        for i in range(0, nx, step):
            for j in range(0, ny, step):
                for k in range(0, nz, step):
                    out[i : i + step, j : j + step, k : k + step] = self._block(
                        axes[0][i : i + step], axes[1][j : j + step], axes[2][k : k + step]
                    )
        return out


def _separable_box(qx: np.ndarray, qy: np.ndarray, qz: np.ndarray) -> np.ndarray:
    """Box SDF (k, nx, ny, nz) from face offsets qx, qy (k, nx, ny) and qz (k, nz) (|local| -
    half size, as in ``_boxes``): length of the positive part plus the inside term."""
    outside_xy = np.maximum(qx, 0.0) ** 2 + np.maximum(qy, 0.0) ** 2
    outside = np.sqrt(outside_xy[..., None] + (np.maximum(qz, 0.0) ** 2)[:, None, None, :])
    inside = np.minimum(np.maximum(np.maximum(qx, qy)[..., None], qz[:, None, None, :]), 0.0)
    return outside + inside
