"""Log-odds occupancy fused over time in a rolling world-frame grid (hard and soft layers).

Obstacles persist when they leave the view; free space seen through reliable pixels wears them
down; anything not observed for decay_s is forgotten. Dense numpy, one update per voxel per frame.
"""

from __future__ import annotations

import logging

import numpy as np

from trustnav_mapping.config import MappingConfig
from trustnav_mapping.observation import Observation

log = logging.getLogger(__name__)

NEVER = np.float32(-np.inf)


class FusedMap:
    """A world grid of config.world_shape voxels that rolls with the vehicle.

    Cell [i, j, k] is world voxel ``origin_index + (i, j, k)``; world voxel n spans
    [n * res, (n + 1) * res) on each axis. Arrays (all (X, Y, Z) float32): ``hard`` and ``soft``
    log-odds (0 = unknown), ``last_seen`` seconds since the first frame (-inf = never, or
    forgotten).
    """

    def __init__(self, config: MappingConfig) -> None:
        self.config = config
        self.shape = np.array(config.world_shape, dtype=np.int64)
        self.hard = np.zeros(config.world_shape, dtype=np.float32)
        self.soft = np.zeros(config.world_shape, dtype=np.float32)
        self.last_seen = np.full(config.world_shape, NEVER, dtype=np.float32)
        self.origin_index: np.ndarray | None = None
        self._delta_hard = np.zeros(self.hard.size, dtype=np.float32)
        self._delta_soft = np.zeros(self.hard.size, dtype=np.float32)
        self._last_decay_s = -np.inf

    def reset(self) -> None:
        """Forget everything (after a relocalisation the old map is in the wrong frame)."""
        self.hard[:] = 0.0
        self.soft[:] = 0.0
        self.last_seen[:] = NEVER
        self.origin_index = None

    def ensure_contains(self, lo: np.ndarray, size: np.ndarray) -> None:
        """Make world voxels [lo, lo + size) part of the grid, recentring on them (and dropping
        what falls off the far side) when they are not."""
        lo = np.asarray(lo, dtype=np.int64)
        size = np.asarray(size, dtype=np.int64)
        if self.origin_index is not None:
            rel = lo - self.origin_index
            if np.all(rel >= 0) and np.all(rel + size <= self.shape):
                return
        new_origin = lo + size // 2 - self.shape // 2
        if self.origin_index is None:
            self.origin_index = new_origin
            return
        shift = new_origin - self.origin_index
        log.debug("recentring world grid by %s voxels", shift.tolist())
        for name in ("hard", "soft", "last_seen"):
            old = getattr(self, name)
            new = np.full_like(old, NEVER if name == "last_seen" else 0.0)
            src = tuple(
                slice(max(s, 0), min(n, n + s)) for s, n in zip(shift, self.shape, strict=True)
            )
            dst = tuple(
                slice(max(-s, 0), min(n, n - s)) for s, n in zip(shift, self.shape, strict=True)
            )
            new[dst] = old[src]
            setattr(self, name, new)
        self.origin_index = new_origin

    def flat_index(self, points: np.ndarray) -> np.ndarray:
        """int64 flat indices of the cells holding float (N, 3) world points [m]; points outside
        the grid are dropped."""
        if self.origin_index is None or len(points) == 0:
            return np.zeros(0, dtype=np.int64)
        idx = np.floor(points * np.float32(1.0 / self.config.resolution_m)).astype(np.int64)
        idx -= self.origin_index
        inside = np.all((idx >= 0) & (idx < self.shape), axis=1)
        idx = idx[inside]
        return np.ravel_multi_index((idx[:, 0], idx[:, 1], idx[:, 2]), tuple(self.shape))

    def integrate(self, obs: Observation, stamp_s: float) -> None:
        """Fold one frame in. Each touched voxel changes once: a depth hit wins over a virtual hit,
        which wins over a free-space miss, so a frame never clears what it also sees as solid."""
        c = self.config
        free = self.flat_index(obs.free_points)
        depth = self.flat_index(obs.depth_points)
        virtual = self.flat_index(obs.virtual_hard)
        soft = self.flat_index(obs.virtual_soft)
        dh, ds = self._delta_hard, self._delta_soft
        dh[free] = -c.log_odds_miss
        ds[free] = -c.log_odds_miss
        dh[virtual] = c.log_odds_hit * c.weight_virtual
        dh[depth] = c.log_odds_hit * c.weight_depth
        ds[soft] = c.log_odds_hit * c.weight_soft
        touched = np.concatenate([free, depth, virtual, soft])
        for grid, delta in ((self.hard, dh), (self.soft, ds)):
            flat = grid.reshape(-1)
            flat[touched] = np.clip(flat[touched] + delta[touched], c.log_odds_min, c.log_odds_max)
            delta[touched] = 0.0
        self.last_seen.reshape(-1)[touched] = stamp_s
        self.decay(stamp_s)

    def decay(self, now_s: float) -> None:
        """Forget voxels last observed more than decay_s ago. Swept every decay_s / 10 of map time,
        so a voxel goes within 1.1 decay_s of its last observation."""
        c = self.config
        if not np.isfinite(c.decay_s) or now_s - self._last_decay_s < c.decay_s / 10:
            return
        self._last_decay_s = now_s
        stale = self.last_seen < np.float32(now_s - c.decay_s)
        self.hard[stale] = 0.0
        self.soft[stale] = 0.0
        self.last_seen[stale] = NEVER

    def window(self, lo: np.ndarray, size: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Occupancy of world voxels [lo, lo + size): (hard, soft, observed), bool (nx, ny, nz).
        Call ensure_contains(lo, size) first."""
        if self.origin_index is None:
            raise RuntimeError("the map holds no frame yet")
        rel = np.asarray(lo, dtype=np.int64) - self.origin_index
        sl = tuple(slice(int(r), int(r + n)) for r, n in zip(rel, size, strict=True))
        thr = np.float32(self.config.occupied_above)
        return self.hard[sl] > thr, self.soft[sl] > thr, self.last_seen[sl] > NEVER
