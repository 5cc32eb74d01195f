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
#: evidence codes, in order of precedence (a frame gives each voxel its highest one)
_FREE, _SOFT_GUESS, _SOFT, _HARD_GUESS, _HARD, _DEPTH = range(1, 7)
#: a cell nothing is known about: hard and soft log-odds 0, never seen
UNKNOWN = np.array([0.0, 0.0, NEVER], dtype=np.float32)


class FusedMap:
    """A world grid of config.world_shape voxels that rolls with the vehicle.

    Cell [i, j, k] is world voxel ``origin_index + (i, j, k)``; world voxel n spans
    [n * res, (n + 1) * res) on each axis. ``cells`` is float32 (X, Y, Z, 3): hard log-odds, soft
    log-odds (0 = unknown) and the time last seen [s since the first frame] (-inf = never, or
    forgotten), side by side so that one random access per voxel reads or writes all three.
    """

    def __init__(self, config: MappingConfig) -> None:
        self.config = config
        self.shape = np.array(config.world_shape, dtype=np.int64)
        self.cells = np.empty((*config.world_shape, 3), dtype=np.float32)
        self.cells[:] = UNKNOWN
        self.origin_index: np.ndarray | None = None
        # One spare byte (for points outside the grid), padded to whole 8-byte words for
        # _nonzero_bytes.
        self._evidence = np.zeros(-(-(self.cells[..., 0].size + 1) // 8) * 8, dtype=np.uint8)
        self._last_decay_s = -np.inf
        self._bounds: tuple[np.ndarray, np.ndarray] | None = None

    @property
    def hard(self) -> np.ndarray:
        """float32 (X, Y, Z) hard-layer log-odds (a view)."""
        return self.cells[..., 0]

    @property
    def soft(self) -> np.ndarray:
        """float32 (X, Y, Z) soft-layer log-odds (a view)."""
        return self.cells[..., 1]

    @property
    def last_seen(self) -> np.ndarray:
        """float32 (X, Y, Z) time last observed [s since the first frame], -inf never (a view)."""
        return self.cells[..., 2]

    def reset(self) -> None:
        """Forget everything (after a relocalisation the old map is in the wrong frame)."""
        self.cells[:] = UNKNOWN
        self.origin_index = None
        self._last_decay_s = -np.inf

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
        new = np.empty_like(self.cells)
        new[:] = UNKNOWN
        if np.all(np.abs(shift) < self.shape):  # else nothing of the old window overlaps
            pairs = list(zip(shift.tolist(), self.shape.tolist(), strict=True))
            src = tuple(slice(max(s, 0), n + min(s, 0)) for s, n in pairs)
            dst = tuple(slice(max(-s, 0), n - max(s, 0)) for s, n in pairs)
            new[dst] = self.cells[src]
        self.cells = new
        self.origin_index = new_origin

    def flat_index(self, points: np.ndarray) -> np.ndarray:
        """int64 flat indices of the cells holding float (N, 3) world points [m], -1 for points
        outside the grid."""
        if self.origin_index is None or len(points) == 0:
            return np.full(len(points), -1, dtype=np.int64)
        return self._cell_index(points, -1, clamp=True).astype(np.int64)

    def _cell_index(self, points: np.ndarray, outside: int, clamp: bool) -> np.ndarray:
        """int32 flat cell indices of float (N, 3) world points, ``outside`` for points beyond the
        grid. One axis at a time (contiguous passes over a column are several times faster than
        whole-row arithmetic on (N, 3)): floor, then one unsigned compare per axis catches both
        ends. clamp: first clamp to [-1, n] (NaN too), for points that may be non-finite or beyond
        the integer range; an observation's points are neither (finite, within max_depth_m of a
        camera inside the grid)."""
        inv = np.float32(1.0 / self.config.resolution_m)
        nx, ny, nz = (int(n) for n in self.shape)
        index = np.int32 if nx * ny * nz < 2**31 - 1 else np.int64
        unsigned = np.uint32 if index is np.int32 else np.uint64
        flat = inside = None
        for axis, (n, step) in enumerate(((nx, ny * nz), (ny, nz), (nz, 1))):
            q = points[:, axis] * inv
            q -= np.float32(self.origin_index[axis])
            if clamp:
                np.fmax(q, np.float32(-1.0), out=q)  # fmax/fmin turn NaN into the bound
                np.fmin(q, np.float32(n), out=q)
            np.floor(q, out=q)
            i = q.astype(index)
            ok = i.view(unsigned) < unsigned(n)  # -1 wraps round to the largest value
            if flat is None:
                flat, inside = i * index(step), ok
                continue
            if step != 1:
                i *= index(step)
            flat += i
            inside &= ok
        flat[~inside] = outside
        return flat

    def integrate(
        self, obs: Observation, stamp_s: float, vehicle: np.ndarray | None = None
    ) -> None:
        """Fold one frame in. Each touched voxel takes the frame's strongest evidence about it, once:
        a depth hit, else a virtual hard hit, else a soft hit (in each virtual layer a slab's point
        before a guess, Observation.hard_guess), else a free-space miss; so a frame never clears what it
        also sees as solid, and a voxel crossed by many rays moves once. vehicle: where it is
        [m, world], for decay; None: the camera."""
        evidence = self._evidence
        # Later writes win: the order of the codes is the order of precedence. Points outside
        # the grid all write one spare byte past its end, cleared again before the scan.
        spare = self.cells[..., 0].size
        if self.origin_index is not None:
            self._mark(obs.free_points, _FREE, spare)
            self._mark_virtual(obs.virtual_soft, obs.soft_guess, 1, (_SOFT_GUESS, _SOFT), spare)
            self._mark_virtual(obs.virtual_hard, obs.hard_guess, 0, (_HARD_GUESS, _HARD), spare)
            self._mark(obs.depth_points, _DEPTH, spare)
        evidence[spare] = 0
        touched = _nonzero_bytes(evidence)  # unique and sorted: the updates below run in order
        codes = evidence[touched]
        evidence[touched] = 0
        cells = self.cells.reshape(-1, 3)
        current = np.take(cells, touched, axis=0)
        # Whole contiguous rows: strided column updates and np.clip are several times slower,
        # and so is a bound broadcast along rows of three (1.8 against 0.2 ms for 120k cells).
        current += np.take(self._changes(), codes, axis=0)
        low, high = self._log_odds_bounds(len(current))
        flat = current.reshape(-1)
        np.minimum(flat, high, out=flat)
        np.maximum(flat, low, out=flat)
        current[:, 2] = stamp_s
        # Whole 12-byte cells scatter about twice as fast as rows of three floats.
        cell = np.dtype((np.void, cells.itemsize * 3))
        cells.view(cell).reshape(-1)[touched] = current.view(cell).reshape(-1)
        self.decay(stamp_s, obs.camera_position if vehicle is None else vehicle)

    def _changes(self) -> np.ndarray:
        """float32 (7, 3): the change of a cell (hard log-odds, soft log-odds, last seen) per
        evidence code (_FREE .. _DEPTH; 0 = none)."""
        c = self.config
        hit, guess = c.log_odds_hit, c.log_odds_hit * c.weight_guess
        return np.array(
            [
                [0.0, 0.0, 0.0],
                [-c.log_odds_miss, -c.log_odds_miss, 0.0],
                [0.0, guess * c.weight_soft, 0.0],
                [0.0, hit * c.weight_soft, 0.0],
                [guess * c.weight_virtual, 0.0, 0.0],
                [hit * c.weight_virtual, 0.0, 0.0],
                [hit * c.weight_depth, 0.0, 0.0],
            ],
            dtype=np.float32,
        )

    def _mark(self, cloud: np.ndarray, code: int, spare: int) -> None:
        """Write ``code`` into the evidence byte of every cell a point of ``cloud`` lies in."""
        if len(cloud):
            self._evidence[self._cell_index(cloud, spare, clamp=False)] = code

    def _mark_virtual(
        self,
        cloud: np.ndarray,
        is_guess: np.ndarray | None,
        layer: int,
        codes: tuple[int, int],
        spare: int,
    ) -> None:
        """Mark a virtual cloud of ``layer``: its guesses (is_guess, Observation.hard_guess; None:
        none are) with codes[0], the points a slab placed with codes[1], which overrides it."""
        if not len(cloud):
            return
        guess, slab = codes
        index = self._cell_index(cloud, spare, clamp=False)
        if is_guess is None:
            self._evidence[index] = slab
            return
        if self.config.guess_free_below is not None:
            keep = ~self._known_free(index, is_guess, layer, spare)
            index, is_guess = index[keep], is_guess[keep]
        self._evidence[index[is_guess]] = guess
        self._evidence[index[~is_guess]] = slab

    def _log_odds_bounds(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """(low, high) float32 (3 n,): the log-odds limits of n cells laid out as ``cells`` (the
        time last seen unbounded), kept between frames and grown as needed."""
        if self._bounds is None or len(self._bounds[0]) < 3 * n:
            c = self.config
            rows = max(n, 2 * (0 if self._bounds is None else len(self._bounds[0]) // 3))
            low = np.float32([c.log_odds_min, c.log_odds_min, -np.inf])
            high = np.float32([c.log_odds_max, c.log_odds_max, np.inf])
            self._bounds = (np.tile(low, rows), np.tile(high, rows))
        return self._bounds[0][: 3 * n], self._bounds[1][: 3 * n]

    def _known_free(
        self, index: np.ndarray, is_guess: np.ndarray, layer: int, spare: int
    ) -> np.ndarray:
        """bool per point of a virtual cloud (cell ``index``): a guess (is_guess) in a cell the
        map holds as free (log-odds of ``layer`` at or below config.guess_free_below). A guess
        says only that something may lie along its ray, and space seen empty through reliable
        pixels before says where it does not."""
        candidate = is_guess & (index != spare)
        value = self.cells.reshape(-1, 3)[index[candidate], layer]
        known = np.zeros(len(index), dtype=bool)
        known[candidate] = value <= np.float32(self.config.guess_free_below)
        return known

    def decay(self, now_s: float, vehicle: np.ndarray | None = None) -> None:
        """Forget voxels last observed more than decay_s ago, except those within decay_keep_m of
        ``vehicle`` [m, world] along every axis (it may be right beside them). Swept every
        decay_s / 10 of map time, so a voxel goes within 1.1 decay_s of its last observation (or
        of the vehicle leaving it)."""
        c = self.config
        if not np.isfinite(c.decay_s) or now_s - self._last_decay_s < c.decay_s / 10:
            return
        self._last_decay_s = now_s
        # Only cells seen once and not since: rewriting the never-seen majority cost ~35 ms.
        last_seen = self.last_seen
        stale = last_seen < np.float32(now_s - c.decay_s)
        stale &= last_seen > NEVER
        if vehicle is not None and c.decay_keep_m > 0 and self.origin_index is not None:
            world_voxel = np.floor(np.asarray(vehicle, dtype=np.float64) / c.resolution_m)
            cell = world_voxel.astype(np.int64) - self.origin_index
            reach = int(np.ceil(c.decay_keep_m / c.resolution_m))
            lo = np.clip(cell - reach, 0, self.shape)
            hi = np.clip(cell + reach + 1, 0, self.shape)
            stale[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]] = False
        cells = self.cells.reshape(-1, 3)
        cell = np.dtype((np.void, cells.itemsize * 3))
        cells.view(cell).reshape(-1)[np.flatnonzero(stale)] = UNKNOWN.view(cell)[0]

    def window(self, lo: np.ndarray, size: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Occupancy of world voxels [lo, lo + size): (hard, soft, observed), bool (nx, ny, nz).
        Call ensure_contains(lo, size) first."""
        if self.origin_index is None:
            raise RuntimeError("the map holds no frame yet")
        rel = np.asarray(lo, dtype=np.int64) - self.origin_index
        block = self.cells[tuple(slice(int(r), int(r + n)) for r, n in zip(rel, size, strict=True))]
        thr = np.float32(self.config.occupied_above)
        return block[..., 0] > thr, block[..., 1] > thr, block[..., 2] > NEVER


def _nonzero_bytes(codes: np.ndarray) -> np.ndarray:
    """Sorted indices of the non-zero entries of a uint8 array whose length is a multiple of 8:
    scans it as 64-bit words first, several times faster than np.flatnonzero on a sparse array."""
    words = np.flatnonzero(codes.view(np.uint64))
    within = np.flatnonzero(codes.reshape(-1, 8)[words])  # 1-D: much cheaper than 2-D nonzero
    index = np.take(words, within >> 3)
    index <<= 3
    index |= within & 7
    return index
