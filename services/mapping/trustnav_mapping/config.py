"""Validated settings of the mapping core: grids, sensor range, reliability stages, log-odds, ESDF.

One frozen model so a map, its bench and its evaluation run from the same numbers, loadable from
JSON/TOML and rejecting bad values with the name of the field that is wrong.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from trustnav_schemas.concepts import TAU_HARD, TAU_SOFT

Extent = tuple[float, float, float]


class MappingConfig(BaseModel):
    """Everything the mapping core needs. Lengths in metres, times in seconds."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    # --- grids -----------------------------------------------------------------------------
    resolution_m: float = Field(0.1, gt=0.0, le=1.0, description="voxel edge of every grid [m]")
    local_extent_m: Extent = Field(
        (8.0, 8.0, 3.0), description="ESDF grid that follows the vehicle, x/y/z [m]"
    )
    world_extent_m: Extent = Field(
        (16.0, 16.0, 6.0),
        description="fused world grid that keeps what left the view; recentred on the vehicle "
        "when the local grid would leave it, x/y/z [m]",
    )

    # --- sensor ----------------------------------------------------------------------------
    near_m: float = Field(0.3, gt=0.0, description="depth closer than this is ignored [m]")
    far_m: float = Field(
        5.0, gt=0.0, description="depth beyond this is not a hit; rays carve up to it [m]"
    )
    max_depth_m: float = Field(
        20.0,
        gt=0.0,
        description="readings beyond this are garbage, not free space to far_m: ignored [m]",
    )
    pixel_stride: int = Field(
        0,
        ge=0,
        description="read every n-th pixel in u and v; 0 = automatic, the widest stride whose "
        "rays stay under 0.9 voxel apart at far_m",
    )

    # --- reliability stages (paper: tau_h = 0.3, tau_s = 0.6) ------------------------------
    tau_hard: float = Field(
        TAU_HARD, ge=0.0, le=1.0, description="M <= tau_hard: virtual hard obstacle"
    )
    tau_soft: float = Field(
        TAU_SOFT, ge=0.0, le=1.0, description="tau_hard < M <= tau_soft: soft layer"
    )
    virtual_step_m: float = Field(
        0.0, ge=0.0, description="spacing of virtual points along a ray; 0 = one voxel [m]"
    )
    virtual_start: Literal["plane", "border", "near"] = Field(
        "plane",
        description="where an unreliable pixel's virtual points go: 'near' from near_m to far_m "
        "(the paper's whole ray); 'border' from virtual_margin_m before the nearest reliable "
        "depth around its unreliable region to far_m (whole ray when the region touches the "
        "image edge); 'plane' a slab about the plane fitted to the reliable ring around its "
        "region (plane_margin_m in front, plane_thickness_m behind), 'border' where the ring "
        "is not one plane",
    )
    virtual_end: Literal["reading", "far"] = Field(
        "reading",
        description="'border' and 'plane': where the virtual points of an unreliable pixel no "
        "slab bounds end: 'reading' plane_thickness_m (plus the stereo tolerance) past the "
        "pixel's own depth reading, which glass, mirrors and glossy floors put behind the "
        "surface that fooled the sensor; far_m where it has none. 'far': always far_m (the paper)",
    )
    virtual_margin_m: float = Field(
        0.5, ge=0.0, description="'border' start: this far before the surrounding surface [m]"
    )
    virtual_border_px: int = Field(
        3, ge=1, description="'border' and 'plane': width of the ring read around a region [px]"
    )
    plane_margin_m: float = Field(
        0.1,
        ge=0.0,
        description="'plane': the slab begins this far in front of the plane (its fit holds to a "
        "few centimetres; the planner keeps its own radius and margin) [m]",
    )
    plane_thickness_m: float = Field(
        0.2,
        ge=0.0,
        description="'plane': the slab ends this far behind the plane (a voxel or more, so that "
        "the ESDF sees a solid) [m]",
    )
    floor_z_m: float | None = Field(
        0.0,
        description="'plane': world height of the floor (ArduPilot's home and the sim's floor "
        "are at 0); an unreliable pixel reading the floor or below it sees a glossy floor, "
        "which then gets a slab instead of a wedge of virtual obstacles over it. None: no "
        "floor rule [m]",
    )
    region_cell_px: int = Field(
        1,
        ge=1,
        le=8,
        description="'border' and 'plane': the region rules run on cells this many image pixels "
        "wide (where the base grid is finer). 2 halves their cost at 320x240 (observe 1.3-1.8 ms "
        "faster on demo frames), but its cells grow the unreliable regions by up to a pixel: four "
        "mirror_corridor demo flights took 62-92 s with it, four without it 47-72 s (2026-12-17)",
    )
    plane_tolerance_m: float = Field(
        0.03,
        gt=0.0,
        description="'plane': a ring point is on the plane within this plus "
        "plane_tolerance_per_m2 times its squared depth (stereo error grows with depth squared) [m]",
    )
    plane_tolerance_per_m2: float = Field(0.01, ge=0.0, description="see plane_tolerance_m [1/m]")
    plane_min_inliers: float = Field(
        0.85, gt=0.0, le=1.0, description="'plane': share of the ring that must lie on the plane"
    )
    plane_min_spread_m: float = Field(
        0.1,
        gt=0.0,
        description="'plane': the ring must spread this far (standard deviation) along both axes "
        "of the plane; a ring along one line (the foot of a pane) does not fix its plane [m]",
    )

    # --- log-odds occupancy ----------------------------------------------------------------
    log_odds_hit: float = Field(0.85, gt=0.0, description="added to a voxel holding a hit")
    log_odds_miss: float = Field(
        0.4, gt=0.0, description="subtracted from a voxel a reliable ray crosses"
    )
    log_odds_min: float = Field(-2.0, lt=0.0, description="clamp: how free a voxel can get")
    log_odds_max: float = Field(3.5, gt=0.0, description="clamp: how occupied a voxel can get")
    occupied_above: float = Field(0.0, description="log-odds above this count as an obstacle")
    weight_depth: float = Field(1.0, gt=0.0, description="hit weight of a measured depth point")
    weight_virtual: float = Field(1.0, gt=0.0, description="hit weight of a virtual hard point")
    weight_soft: float = Field(1.0, gt=0.0, description="hit weight of a soft-layer point")
    weight_guess: float = Field(
        0.4,
        gt=0.0,
        description="hit weight factor of a guessed virtual point (one no slab places: the "
        "border and near rules say only that something may lie along its ray): one look at the "
        "voxel's free space through reliable pixels clears it (0.4 x log_odds_hit < "
        "log_odds_miss). A guess still marks its voxel in the frame that makes it; 1: as strong "
        "as any other evidence",
    )
    guess_free_below: float | None = Field(
        -0.8,
        description="a guessed virtual point (see weight_guess) leaves a voxel the map holds at "
        "or below this log-odds free (-0.8: seen empty through reliable pixels twice more than "
        "solid); None: every virtual point marks its voxel, as the paper's rule does",
    )
    surface_margin_m: float = Field(
        0.15, ge=0.0, description="free-space carving stops this short of the measured depth [m]"
    )
    decay_s: float = Field(
        30.0, gt=0.0, description="voxels not observed for this long are forgotten (inf: never) [s]"
    )
    decay_keep_m: float = Field(
        2.0,
        ge=0.0,
        description="voxels within this of the vehicle along every axis are not forgotten: a wall "
        "beside a vehicle that has hovered for decay_s looking elsewhere is still there (without it, "
        "one so forgotten is flown into) [m]",
    )

    # --- ESDF ------------------------------------------------------------------------------
    truncation_m: float = Field(
        2.0, gt=0.0, description="signed distances are clipped to +-this [m]"
    )
    edt_threads: int = Field(1, ge=1, le=64, description="threads of the distance transform")

    @model_validator(mode="after")
    def _check(self) -> MappingConfig:
        res = self.resolution_m
        for name in ("local_extent_m", "world_extent_m"):
            ext = getattr(self, name)
            if any(not math.isfinite(e) or e < 2 * res for e in ext):
                raise ValueError(f"{name} must be three finite lengths >= 2 voxels, got {ext}")
        if any(w < loc for w, loc in zip(self.world_extent_m, self.local_extent_m, strict=True)):
            raise ValueError(
                f"world_extent_m {self.world_extent_m} must contain local_extent_m {self.local_extent_m}"
            )
        if not self.near_m < self.far_m <= self.max_depth_m:
            raise ValueError(
                f"need near_m < far_m <= max_depth_m, got {self.near_m}, {self.far_m}, "
                f"{self.max_depth_m}"
            )
        if not self.tau_hard < self.tau_soft:
            raise ValueError(f"tau_hard ({self.tau_hard}) must be below tau_soft ({self.tau_soft})")
        if self.virtual_step_m > res + 1e-9:
            raise ValueError(
                f"virtual_step_m ({self.virtual_step_m}) must not exceed the voxel ({res}): "
                "virtual rays would leave holes an ESDF cannot see"
            )
        if not self.log_odds_min < self.occupied_above < self.log_odds_max:
            raise ValueError(
                f"occupied_above ({self.occupied_above}) must lie inside "
                f"[log_odds_min, log_odds_max] = [{self.log_odds_min}, {self.log_odds_max}]"
            )
        return self

    @property
    def local_shape(self) -> tuple[int, int, int]:
        """(nx, ny, nz) voxels of the ESDF grid."""
        return _shape(self.local_extent_m, self.resolution_m)

    @property
    def world_shape(self) -> tuple[int, int, int]:
        """(nx, ny, nz) voxels of the fused world grid."""
        return _shape(self.world_extent_m, self.resolution_m)

    def virtual_depths(self) -> np.ndarray:
        """float32 (D,) depths [m] along a ray where virtual points go: near_m .. far_m inclusive,
        evenly spaced no wider than virtual_step_m (or one voxel)."""
        step = self.virtual_step_m or self.resolution_m
        count = math.ceil((self.far_m - self.near_m) / step - 1e-9) + 1
        return np.linspace(self.near_m, self.far_m, count, dtype=np.float32)

    def stride_for(self, fx: float, fy: float) -> int:
        """Pixel stride for a camera: the configured one, or the widest whose neighbouring rays
        are under 0.9 voxel apart at far_m (wider would leave holes; narrower only repeats work)."""
        if self.pixel_stride:
            return self.pixel_stride
        return max(1, math.floor(0.9 * self.resolution_m * min(fx, fy) / self.far_m))


def _shape(extent: Extent, res: float) -> tuple[int, int, int]:
    return tuple(max(2, round(e / res)) for e in extent)  # type: ignore[return-value]
