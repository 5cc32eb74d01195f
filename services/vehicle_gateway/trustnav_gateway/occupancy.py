"""The occupied-voxel check: does a path enter an obstacle of the mapping's ESDF (hard layer)?

Pure numpy, no bus: the supervisor runs it on every new plan and again on the flown plan whenever
a new map arrives. The rule is written down in the package README.

What counts as occupied, and why:

- **Nearest voxel, not trilinear.** A point reads the value of the voxel whose cell contains it.
  The mapping (``trustnav_mapping.esdf.signed_distance``) gives an obstacle's outermost voxels
  exactly 0, deeper ones negative values, and free voxels at least one voxel edge. Interpolated
  between a one-voxel wall (0) and its free neighbours (+1 voxel), the distance is above 0
  everywhere except on the wall's centre plane, so a crossing sampled every half voxel would pass
  the wall. Per voxel, the cell of the wall is occupied through its whole thickness, and a path
  sampled every half voxel cannot cross a cell without a sample in it.
- **At or below the clearance** ``clearance_m`` [default 0.0 m]: with 0, exactly the voxels the
  mapping calls occupied (0 and below). The margin is 0 and not the vehicle's radius because the
  planner already keeps its radius (CHOMP's obstacle cost on the same ESDF): the gateway only
  vetoes what enters an obstacle, and does not second-guess a plan that the planner deliberately
  sends close to a wall, through a narrow door, with a margin of its own. With nearest-voxel
  reads the clearance acts in steps of the map's distances (a clearance below one voxel edge
  equals 0 on the mapping's grids).
- **Non-finite voxels** (NaN, inf: a corrupted map) count as occupied.
- **Outside the grid** is unknown and is not refused: the local grid follows the vehicle, the
  planner plans beyond it, and what lies there will be checked when a map covers it.
- **Escape.** A vehicle can sit inside what the map calls an obstacle: a virtual obstacle put where
  the camera could not be trusted (next to glass), or a voxel it grazes. Refusing every path that
  starts there would freeze it there. So the leading run of occupied points within
  ``escape_radius_m`` of the vehicle is allowed; the first free point ends the exemption, and
  anything occupied after it is refused, even within the radius: a path may leave the obstacle the
  vehicle is in, but not cross a wall next to a vehicle in free space, nor go back in. A vehicle
  deeper inside an obstacle than the radius holds where it is until the map clears.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from trustnav_schemas.messages import EsdfMap


@dataclass(frozen=True)
class OccupancyGrid:
    """The hard layer of one EsdfMap, as the gateway reads it.

    hard: signed distance [m] to hard obstacles (nx, ny, nz), float16 or float32 as received,
    negative inside; index order [ix, iy, iz] along world x, y, z. origin: [m] (3,) world ENU
    centre of voxel (0, 0, 0). resolution_m: [m] voxel edge. stamp_ns: the map's stamp.
    """

    hard: np.ndarray
    origin: np.ndarray
    resolution_m: float
    stamp_ns: int

    def __post_init__(self) -> None:
        if self.hard.ndim != 3:
            raise ValueError(f"hard layer must be (nx, ny, nz), got shape {self.hard.shape}")
        if self.origin.shape != (3,) or not np.all(np.isfinite(self.origin)):
            raise ValueError(f"origin must be a finite (x, y, z), got {self.origin}")
        if not (math.isfinite(self.resolution_m) and self.resolution_m > 0):
            raise ValueError(f"resolution_m must be finite and > 0, got {self.resolution_m}")

    @classmethod
    def from_map(cls, esdf: EsdfMap) -> OccupancyGrid:
        return cls(
            hard=esdf.hard,
            origin=np.asarray(esdf.origin, dtype=np.float64),
            resolution_m=float(esdf.resolution_m),
            stamp_ns=int(esdf.stamp_ns),
        )

    def distances(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The hard distance [m] of the voxel containing each world point (N, 3) [m].

        Returns (distance float64 (N,), inside bool (N,)): inside when the point lies in a voxel
        of the grid (within half a voxel of a voxel centre on every axis). Points outside read
        NaN with inside False; a non-finite voxel reads NaN or inf with inside True.
        """
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        distance = np.full(len(p), np.nan)
        with np.errstate(invalid="ignore"):
            index = np.floor((p - self.origin) / self.resolution_m + 0.5)
            inside = np.all((index >= 0) & (index < self.hard.shape), axis=1)
        ix, iy, iz = index[inside].astype(np.int64).T
        distance[inside] = self.hard[ix, iy, iz]
        return distance, inside


@dataclass(frozen=True)
class Hit:
    """The first occupied point of a path: its index in the path, position [m] (3,) world ENU and
    the hard distance [m] there (NaN or inf for a non-finite voxel)."""

    index: int
    position: np.ndarray
    distance_m: float

    def describe_distance(self, clearance_m: float) -> str:
        if not math.isfinite(self.distance_m):
            return f"non-finite voxel ({self.distance_m}) counts as occupied"
        return f"hard distance {self.distance_m:.2f} m <= clearance {clearance_m:.2f} m"


def first_occupied(
    grid: OccupancyGrid,
    points: np.ndarray,
    clearance_m: float = 0.0,
    escape_from: np.ndarray | None = None,
    escape_radius_m: float = 0.0,
) -> Hit | None:
    """The first of the path's points (N, 3) [m], in order, that lies in an occupied voxel.

    Occupied: inside the grid with a hard distance <= ``clearance_m`` or non-finite. With
    ``escape_from`` (the vehicle's position [m]), the leading run of occupied points within
    ``escape_radius_m`` of it is exempt (see the module docstring). The caller samples the path
    at most half a voxel apart. None: the path is clear (or outside the grid).
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    distance, inside = grid.distances(p)
    with np.errstate(invalid="ignore"):
        occupied = inside & (~np.isfinite(distance) | (distance <= clearance_m))
    if escape_from is not None and escape_radius_m > 0:
        near = np.linalg.norm(p - np.asarray(escape_from, dtype=np.float64), axis=1)
        leaving = np.cumprod(occupied & (near <= escape_radius_m)).astype(bool)
        occupied &= ~leaving
    if not occupied.any():
        return None
    i = int(np.argmax(occupied))
    return Hit(index=i, position=p[i].copy(), distance_m=float(distance[i]))


def segment_points(start: np.ndarray, end: np.ndarray, spacing_m: float) -> np.ndarray:
    """Points (N, 3) [m] along the straight segment start -> end, at most ``spacing_m`` apart."""
    start, end = np.asarray(start, dtype=np.float64), np.asarray(end, dtype=np.float64)
    pieces = max(1, math.ceil(float(np.linalg.norm(end - start)) / spacing_m))
    return start + np.linspace(0.0, 1.0, pieces + 1)[:, None] * (end - start)
