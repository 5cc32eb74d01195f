"""Guidance and scoring costs: CHOMP obstacle cost on the hard ESDF layer, a weaker CHOMP cost on the
soft (reliability) layer, and the goal cost, all differentiable in the ego-frame waypoints.

The ESDF is looked up by trilinear interpolation (torch grid_sample), so the sampler can take the
cost gradient through it; the lookup is given the ego -> world transform of the vehicle.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np
import torch
import torch.nn.functional as F

logger = logging.getLogger(__name__)

#: Points nearer the camera than this along its axis do not project into the image [m].
MIN_PROJECTION_DEPTH_M = 0.1


@dataclass
class CostConfig:
    """C = w_obs C_obs + w_goal C_goal + w_perc C_perc (paper, Guidance)."""

    radius_m: float = 0.3  # vehicle radius: d = distance - radius
    obs_epsilon_m: float = 0.5  # eta_obs: CHOMP activation distance on the hard layer
    perc_epsilon_m: float = 1.0  # eta_perc > eta_obs: activation distance on the soft layer
    w_obs: float = 1.0
    # C_goal acts on the last waypoint only; at 0.05 guidance left plans ~1 m short of the goal.
    # Swept on the val split (150 samples, 8 steps, before the flyable choice): 0.05 / 2 / 4 -> 0.96 / 0.56 / 0.52 m with
    # violations 1.8 / 1.2 / 1.1 %; the expert, planned on the true map, ends 0.61 m from the
    # goal (some goals lie beyond the horizon's reach).
    w_goal: float = 4.0
    w_perc: float = 0.3  # "weaker" than the obstacle cost

    def __post_init__(self) -> None:
        for name in ("radius_m", "w_obs", "w_goal", "w_perc"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {value}")
        for name in ("obs_epsilon_m", "perc_epsilon_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0 m, got {value}")
        if self.perc_epsilon_m < self.obs_epsilon_m:
            raise ValueError(
                f"perc_epsilon_m ({self.perc_epsilon_m}) must be >= obs_epsilon_m ({self.obs_epsilon_m}): "
                "the paper's perception cost has the larger activation distance"
            )

    def to_dict(self) -> dict:
        return asdict(self)


def chomp_potential(d: torch.Tensor, epsilon: float) -> torch.Tensor:
    """CHOMP's obstacle potential (Ratliff et al. 2009, eq. 21) of the clearance d = distance - radius [m].

    c(d) = -d + eps/2 for d < 0;  (d - eps)^2 / (2 eps) for 0 <= d <= eps;  0 for d > eps.
    Continuous with a continuous first derivative at d = 0 (value eps/2, slope -1) and d = eps."""
    inside = -d + 0.5 * epsilon
    near = (d - epsilon) ** 2 / (2.0 * epsilon)
    return torch.where(d < 0, inside, torch.where(d <= epsilon, near, torch.zeros_like(d)))


@dataclass
class EgoFrame:
    """The planner's ego frame in the world: origin at the vehicle, z up, x along its heading.

    position: world ENU [m]; yaw: heading about world z [rad]."""

    position: tuple[float, float, float]
    yaw: float

    def __post_init__(self) -> None:
        self.position = tuple(float(v) for v in self.position)
        if len(self.position) != 3 or not all(math.isfinite(v) for v in (*self.position, self.yaw)):
            raise ValueError(
                f"ego frame needs a finite 3-D position and yaw, got {self.position}, {self.yaw}"
            )

    def rotation(self) -> np.ndarray:
        """World-from-ego rotation (3, 3)."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def to_world(self, points: torch.Tensor | np.ndarray) -> torch.Tensor | np.ndarray:
        """Ego-frame points (..., 3) -> world (..., 3)."""
        r = self.rotation()
        if isinstance(points, np.ndarray):
            return points @ r.T + np.asarray(self.position)
        r_t = torch.as_tensor(r, dtype=points.dtype, device=points.device)
        return points @ r_t.T + torch.as_tensor(
            self.position, dtype=points.dtype, device=points.device
        )

    def to_ego(self, points: torch.Tensor | np.ndarray) -> torch.Tensor | np.ndarray:
        """World points (..., 3) -> ego frame (..., 3); vectors (velocities) use ``rotate_to_ego``."""
        if isinstance(points, np.ndarray):
            return (points - np.asarray(self.position)) @ self.rotation()
        r = torch.as_tensor(self.rotation(), dtype=points.dtype, device=points.device)
        return (
            points - torch.as_tensor(self.position, dtype=points.dtype, device=points.device)
        ) @ r

    def rotate_to_ego(self, vectors: np.ndarray) -> np.ndarray:
        """World vectors (..., 3) -> ego frame (rotation only)."""
        return np.asarray(vectors) @ self.rotation()


class EsdfGrid:
    """One ESDF layer as a torch tensor for differentiable trilinear lookups.

    Layout follows EsdfMap: ``distance`` (nx, ny, nz) indexed [ix, iy, iz] along world x, y, z;
    ``origin`` the world position of voxel (0, 0, 0)'s centre; ``resolution_m`` the voxel size.

    Outside the known map a point is free but unknown: the grid is padded with one voxel of
    ``free_distance_m`` (default: the layer's largest value, i.e. the truncation distance), so the
    distance rises smoothly to "far" one voxel beyond the edge and the gradient vanishes there.
    The planner cannot see obstacles it has no map of; ``outside_fraction`` lets it report that.

    ``bounds`` (low, high), world [m]: a box known to hold all free space (the geofence, a room's
    walls, floor and ceiling). Its faces are obstacles everywhere, beyond the grid as well as in it:
    a local grid 3 m tall centred on a vehicle flying at 0.9 m ends below a 3 m ceiling, and a fence
    merged into the grid alone let plans climb out of it into the ceiling.
    """

    def __init__(
        self,
        distance: np.ndarray,
        origin: tuple[float, float, float],
        resolution_m: float,
        free_distance_m: float | None = None,
        name: str = "esdf",
        bounds: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None,
    ) -> None:
        distance = np.asarray(distance, dtype=np.float32)
        if distance.ndim != 3 or min(distance.shape) < 2:
            raise ValueError(
                f"{name}: distance layer must be 3-D with >= 2 voxels per axis, got {distance.shape}"
            )
        if not np.isfinite(distance).all():
            n_bad = int((~np.isfinite(distance)).sum())
            raise ValueError(
                f"{name}: {n_bad} non-finite voxel(s) in the distance layer; refusing to plan through "
                "unknown distances (replace them, e.g. with sanitize_layer)"
            )
        if not (math.isfinite(resolution_m) and resolution_m > 0):
            raise ValueError(f"{name}: resolution_m must be > 0, got {resolution_m}")
        origin = tuple(float(v) for v in origin)
        if len(origin) != 3 or not all(math.isfinite(v) for v in origin):
            raise ValueError(f"{name}: origin must be a finite 3-vector, got {origin}")
        free = float(distance.max()) if free_distance_m is None else float(free_distance_m)
        self.name = name
        self.distance = distance  # (X, Y, Z) [m], finite
        self.shape = distance.shape
        self.resolution_m = float(resolution_m)
        self.origin = origin
        padded = np.pad(distance, 1, mode="constant", constant_values=free)
        # grid_sample's 5-D input is (N, C, D, H, W) and its grid's last axis is (x->W, y->H, z->D):
        # put world z on D and world x on W.
        self._volume = torch.from_numpy(np.ascontiguousarray(padded.transpose(2, 1, 0)))[None, None]
        self._padded_origin = torch.tensor(
            [v - self.resolution_m for v in origin], dtype=torch.float32
        )
        self._padded_extent = torch.tensor(
            [(n + 1) * self.resolution_m for n in self.shape], dtype=torch.float32
        )  # centre of first padded voxel to centre of last: (n + 2 - 1) voxels
        self.bounds = None
        self._bounded: np.ndarray | None = None
        if bounds is not None:
            low, high = (np.asarray(b, dtype=np.float64) for b in bounds)
            if (
                low.shape != (3,)
                or high.shape != (3,)
                or not (np.isfinite(low).all() and np.isfinite(high).all() and (low < high).all())
            ):
                raise ValueError(
                    f"{name}: bounds must be two finite 3-vectors with low < high, got {bounds}"
                )
            self.bounds = (
                torch.tensor(low, dtype=torch.float32),
                torch.tensor(high, dtype=torch.float32),
            )

    def lookup(self, points_world: torch.Tensor) -> torch.Tensor:
        """Trilinear signed distance [m] at world points (..., 3) -> (...); differentiable in the points."""
        lead = points_world.shape[:-1]
        p = points_world.reshape(1, -1, 1, 1, 3)
        origin = self._padded_origin.to(p.dtype)
        extent = self._padded_extent.to(p.dtype)
        # align_corners=True: -1 and +1 are the CENTRES of the first and last voxel, matching the
        # EsdfMap convention that origin is a voxel centre.
        grid = 2.0 * (p - origin) / extent - 1.0
        volume = self._volume.to(p.dtype)
        out = F.grid_sample(
            volume, grid, mode="bilinear", padding_mode="border", align_corners=True
        ).reshape(lead)
        if self.bounds is None:
            return out
        return torch.minimum(out, self.bounds_distance(points_world))

    def bounded_distance(self) -> np.ndarray:
        """float32 (X, Y, Z): the layer at its voxel centres with the faces of ``bounds`` joined
        (what ``lookup`` reads there), for searches over the grid itself (route.py)."""
        if self.bounds is None:
            return self.distance
        if self._bounded is None:
            axes = [
                self.origin[a] + self.resolution_m * np.arange(n) for a, n in enumerate(self.shape)
            ]
            centres = torch.from_numpy(
                np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).astype(np.float32)
            )
            fence = self.bounds_distance(centres).numpy()
            self._bounded = np.minimum(self.distance, fence)
        return self._bounded

    def bounds_distance(self, points_world: torch.Tensor) -> torch.Tensor:
        """Distance [m] of world points (..., 3) to the nearest face of ``bounds``, positive inside
        and negative outside (by the farthest face crossed, unclipped so that guidance always
        points back in); differentiable. Requires bounds."""
        low, high = (b.to(points_world.dtype) for b in self.bounds)
        return torch.minimum(points_world - low, high - points_world).amin(dim=-1)

    def outside_fraction(self, points_world: torch.Tensor) -> float:
        """Share of points (..., 3) outside the mapped volume (voxel centres +- half a voxel)."""
        p = points_world.detach().reshape(-1, 3)
        low = torch.tensor(self.origin, dtype=p.dtype) - 0.5 * self.resolution_m
        high = low + torch.tensor(self.shape, dtype=p.dtype) * self.resolution_m
        outside = ((p < low) | (p > high)).any(dim=-1)
        return float(outside.float().mean()) if p.shape[0] else 0.0


def sanitize_layer(distance: np.ndarray, resolution_m: float) -> tuple[np.ndarray, int]:
    """Replace non-finite voxels by an occupied value (-resolution_m), so a corrupted map can only
    make the planner more cautious. Returns (layer, number of replaced voxels)."""
    distance = np.asarray(distance, dtype=np.float32)
    bad = ~np.isfinite(distance)
    n_bad = int(bad.sum())
    if n_bad:
        distance = np.where(bad, np.float32(-resolution_m), distance)
    return distance, n_bad


@dataclass
class CostTerms:
    """Per-candidate costs, each (K,)."""

    obs: torch.Tensor
    goal: torch.Tensor
    perc: torch.Tensor
    total: torch.Tensor

    def row(self, k: int) -> dict[str, float]:
        return {name: float(getattr(self, name)[k]) for name in ("obs", "goal", "perc", "total")}


def trajectory_costs(
    positions: torch.Tensor,
    goal: torch.Tensor,
    frame: EgoFrame,
    config: CostConfig,
    hard: EsdfGrid | None = None,
    soft: EsdfGrid | None = None,
) -> CostTerms:
    """Costs of K candidate trajectories.

    positions: (K, H, 3) ego-frame waypoints [m]; goal: (3,) ego frame [m].
    C_obs = sum_i chomp(d_hard(p_i) - r, eta_obs), C_perc = sum_i chomp(d_soft(p_i) - r, eta_perc),
    C_goal = ||p_H - g||^2. A missing layer contributes zero (the caller reports it)."""
    zeros = positions.new_zeros(positions.shape[0])
    world = frame.to_world(positions) if (hard is not None or soft is not None) else None
    obs = (
        chomp_potential(hard.lookup(world) - config.radius_m, config.obs_epsilon_m).sum(-1)
        if hard is not None
        else zeros
    )
    perc = (
        chomp_potential(soft.lookup(world) - config.radius_m, config.perc_epsilon_m).sum(-1)
        if soft is not None
        else zeros
    )
    goal_cost = ((positions[:, -1, :] - goal) ** 2).sum(-1)
    total = config.w_obs * obs + config.w_goal * goal_cost + config.w_perc * perc
    return CostTerms(obs=obs, goal=goal_cost, perc=perc, total=total)


def project_reliability(
    points: np.ndarray,
    reliability: np.ndarray,
    intrinsics: Sequence[float],
    T_world_camera: np.ndarray,
    border: bool = False,
) -> np.ndarray:
    """The reliability map bilinearly sampled where each point projects into the image.

    points (..., 3) world [m]; reliability (h, w) in [0, 1]; intrinsics (fx, fy, cx, cy) [px] at
    (w, h), pixel centres at integer u, v; T_world_camera (4, 4) optical frame. Returns (...),
    NaN for points behind the camera or outside the image; border=True: a point in front of the
    camera but outside the image reads the nearest border pixel instead."""
    p = np.asarray(points, dtype=np.float64)
    T = np.linalg.inv(np.asarray(T_world_camera, dtype=np.float64))
    cam = p @ T[:3, :3].T + T[:3, 3]
    fx, fy, cx, cy = (float(v) for v in intrinsics)
    h, w = reliability.shape
    z = cam[..., 2]
    safe_z = np.maximum(z, MIN_PROJECTION_DEPTH_M)
    u = fx * cam[..., 0] / safe_z + cx
    v = fy * cam[..., 1] / safe_z + cy
    if border:
        u, v = np.clip(u, 0, w - 1), np.clip(v, 0, h - 1)
    inside = (z > MIN_PROJECTION_DEPTH_M) & (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)
    out = np.full(p.shape[:-1], math.nan)
    if not inside.any():
        return out
    u, v = u[inside], v[inside]
    u0 = np.minimum(np.floor(u).astype(int), w - 2) if w > 1 else np.zeros(len(u), int)
    v0 = np.minimum(np.floor(v).astype(int), h - 2) if h > 1 else np.zeros(len(v), int)
    u1, v1 = np.minimum(u0 + 1, w - 1), np.minimum(v0 + 1, h - 1)
    a, b = u - u0, v - v0
    m = np.asarray(reliability, dtype=np.float64)
    out[inside] = (
        m[v0, u0] * (1 - a) * (1 - b)
        + m[v0, u1] * a * (1 - b)
        + m[v1, u0] * (1 - a) * b
        + m[v1, u1] * a * b
    )
    return out


def unreliability_cost(
    trajectories: np.ndarray,
    reliability: np.ndarray,
    intrinsics: Sequence[float],
    T_world_camera: np.ndarray,
) -> np.ndarray:
    """C_safe per trajectory (K, H, 3) world [m]: the mean of 1 - M over its waypoints in front of
    the camera, one outside the image reading the nearest border pixel (the training's L_safe,
    measured on the map the planner was given); 0 for a trajectory with none in front. (K,) in
    [0, 1]. Over in-image waypoints only, leaving the view would lower the cost: candidates
    that swerve out of view past a doubted goal were chosen over the approach to it."""
    tau = project_reliability(trajectories, reliability, intrinsics, T_world_camera, border=True)
    in_view = np.isfinite(tau)
    count = in_view.sum(axis=-1)
    total = np.where(in_view, 1.0 - tau, 0.0).sum(axis=-1)
    return np.where(count > 0, total / np.maximum(count, 1), 0.0)
