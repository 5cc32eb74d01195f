"""Expert trajectories: a minimum-cost path on the true map plus virtual obstacles, flown by the quadrotor.

The paper's dataset stages 3-4: unreliable pixels (teacher M <= TAU_HARD) become obstacles along
their rays, the path keeps clear of both by the vehicle radius, and the vehicle model flies it
from the sampled start velocity, so the waypoints are motion a quadrotor can actually make.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import distance_transform_edt
from skimage.graph import MCP_Geometric

from trustnav_schemas.concepts import TAU_HARD
from trustnav_sim.quadrotor import Quadrotor, QuadrotorParams, QuadrotorState, TrackingTarget
from trustnav_sim.quadrotor import roll_pitch_yaw_to_quaternion as _rpy_quaternion
from trustnav_sim.scene import Scene
from trustnav_sim.truth import TrueDistanceField

logger = logging.getLogger(__name__)

#: Beyond this distance [m] the cost volume does not need exact clearance (the cost is flat there).
CLEARANCE_HORIZON_M = 2.0

#: Reasons a start/goal pair is dropped; the dataset counts each.
DROP_REASONS = ("start_blocked", "goal_blocked", "no_path", "unsafe_flight")


@dataclass(frozen=True)
class ExpertConfig:
    """How expert paths are planned and flown (SI units)."""

    horizon: int = 32  # waypoints in a sample
    dt_s: float = 0.1  # [s] between waypoints; waypoint 0 is the start
    radius_m: float = 0.2  # vehicle radius: the flown path keeps at least this from true geometry
    # Planned clearance beyond the radius, to absorb the tracking error of the flown path.
    margin_m: float = 0.15
    resolution_m: float = 0.15  # cost volume voxel size
    # The cost volume extends region_margin_m beyond the start and goal; when that holds no path,
    # one retry with wide_region_margin_m finds the longer detours (around a glass partition).
    region_margin_m: float = 1.5
    wide_region_margin_m: float = 4.0
    max_altitude_m: float = 3.0  # cost volume top, above the floor
    min_altitude_m: float = 0.3  # cost volume bottom, above the floor
    # Cost per metre = 1 + clearance_weight * exp(-(clearance - radius - margin) / clearance_scale_m):
    # the path prefers open space, where both true and virtual obstacles are far.
    clearance_weight: float = 3.0
    clearance_scale_m: float = 0.3
    # Virtual obstacles fill this much [m] of each unreliable pixel's ray, before its true surface.
    virtual_band_m: float = 0.5
    virtual_stride_px: int = 3  # unreliable pixels are subsampled on this grid
    cruise_speed_mps: float = 1.5
    max_accel_mps2: float = 1.5  # speed-profile acceleration along the path
    control_dt_s: float = 0.02  # setpoint rate of the flown reference
    # The expert's vehicle integrates at 100 Hz: waypoints differ from 200 Hz by < 1 cm, at half
    # the cost (the simulated vehicle keeps QuadrotorParams' default rate).
    physics_rate_hz: float = 100.0
    smoothing_m: float = 0.6  # moving-average window on the shortcut path

    def __post_init__(self) -> None:
        positive = (
            "horizon",
            "dt_s",
            "resolution_m",
            "region_margin_m",
            "wide_region_margin_m",
            "max_altitude_m",
            "clearance_scale_m",
            "virtual_stride_px",
            "cruise_speed_mps",
            "max_accel_mps2",
            "control_dt_s",
            "physics_rate_hz",
        )
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"ExpertConfig.{name} must be > 0, got {value!r}")
        for name in (
            "radius_m",
            "margin_m",
            "min_altitude_m",
            "clearance_weight",
            "virtual_band_m",
            "smoothing_m",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"ExpertConfig.{name} must be >= 0, got {value!r}")
        if self.min_altitude_m >= self.max_altitude_m:
            raise ValueError(
                f"ExpertConfig.min_altitude_m ({self.min_altitude_m}) must be below max_altitude_m ({self.max_altitude_m})"
            )
        if self.dt_s < self.control_dt_s or not math.isclose(
            self.dt_s / self.control_dt_s, round(self.dt_s / self.control_dt_s), abs_tol=1e-6
        ):
            raise ValueError(
                f"ExpertConfig.dt_s ({self.dt_s}) must be a whole multiple of control_dt_s ({self.control_dt_s})"
            )


@dataclass(frozen=True)
class ExpertTrajectory:
    """A flown expert trajectory, world ENU. waypoints/velocities (H, 3) at k * dt_s from the start;
    path (M, 3) the geometric path it followed; clearance_m the flown path's minimum true distance."""

    waypoints: np.ndarray
    velocities: np.ndarray
    path: np.ndarray
    clearance_m: float


@dataclass(frozen=True)
class ExpertFailure:
    """Why no expert trajectory exists for a start/goal pair (one of DROP_REASONS)."""

    reason: str
    detail: str


def ego_rotation(yaw: float) -> np.ndarray:
    """3x3 rotation ego -> world for a vehicle heading ``yaw`` [rad] (gravity-aligned, x forward)."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def world_to_ego(points: np.ndarray, position: np.ndarray, yaw: float) -> np.ndarray:
    """(..., 3) world ENU points -> the ego frame of a vehicle at ``position`` heading ``yaw``."""
    return (np.asarray(points, dtype=np.float64) - position) @ ego_rotation(yaw)


def ego_pose(position: np.ndarray, yaw: float) -> np.ndarray:
    """T_world_ego (4, 4) of a vehicle at ``position`` [m] heading ``yaw`` [rad]."""
    T = np.eye(4)
    T[:3, :3] = ego_rotation(yaw)
    T[:3, 3] = position
    return T


def virtual_obstacles(
    reliability: np.ndarray,
    depth_true: np.ndarray,
    intrinsics: tuple[float, float, float, float],
    T_world_camera: np.ndarray,
    band_m: float,
    stride_px: int = 3,
    spacing_m: float = 0.1,
) -> np.ndarray:
    """World points (N, 3) standing for unreliable surfaces: pixels with M <= TAU_HARD, sampled
    every ``stride_px``, back-projected along their rays over the last ``band_m`` before the true
    surface (every ``spacing_m``). reliability/depth_true (H, W); intrinsics (fx, fy, cx, cy) [px]."""
    m = reliability[::stride_px, ::stride_px]
    depth = depth_true[::stride_px, ::stride_px]
    rows, cols = np.nonzero((m <= TAU_HARD) & np.isfinite(depth))
    if rows.size == 0:
        return np.zeros((0, 3))
    fx, fy, cx, cy = intrinsics
    u, v = cols * stride_px, rows * stride_px
    rays = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u, dtype=float)], axis=1)
    ray_norm = np.linalg.norm(rays, axis=1)
    steps = np.arange(0.0, band_m + 1e-9, spacing_m) if band_m > 0 else np.zeros(1)
    # z-depth of each sample: the surface's depth minus the band measured along the ray.
    z = depth[rows, cols][:, None] - steps[None, :] / ray_norm[:, None]
    z = np.maximum(z, 0.0)
    points_camera = rays[:, None, :] * z[..., None]
    T = np.asarray(T_world_camera, dtype=np.float64)
    return points_camera.reshape(-1, 3) @ T[:3, :3].T + T[:3, 3]


class ExpertPlanner:
    """Plans and flies expert trajectories in one scene (true distance field ``truth``)."""

    def __init__(
        self,
        truth: TrueDistanceField,
        config: ExpertConfig | None = None,
        vehicle: QuadrotorParams | None = None,
    ) -> None:
        self.truth = truth
        self.config = config or ExpertConfig()
        floor_z = float(truth.scene.bounds_array[0, 2])
        self.vehicle = vehicle or QuadrotorParams(
            radius_m=self.config.radius_m,
            floor_z_m=floor_z,
            physics_rate_hz=self.config.physics_rate_hz,
        )

    def plan(
        self,
        start: np.ndarray,
        yaw: float,
        v0: np.ndarray,
        goal: np.ndarray,
        virtual_points: np.ndarray | None = None,
        *,
        escape_m: float = 0.0,
        nearest_free_goal: bool = False,
    ) -> ExpertTrajectory | ExpertFailure:
        """Expert trajectory from ``start`` [m] (3,) heading ``yaw`` [rad] with world velocity v0
        [m/s] (3,) to ``goal`` [m] (3,), avoiding true geometry and ``virtual_points`` (N, 3).

        A planner replanning on a live map (not the dataset's expert) meets starts and goals
        its obstacles crowd: ``escape_m`` > 0 lets a start short of the clearance leave through
        the voxels within escape_m that are no closer to an obstacle than it is, and
        ``nearest_free_goal`` replaces a goal short of the clearance by the clear voxel nearest
        to it."""
        cfg = self.config
        start, goal, v0 = (np.asarray(a, dtype=np.float64).reshape(3) for a in (start, goal, v0))
        options = (escape_m, nearest_free_goal)
        result = self._plan_in(cfg.region_margin_m, start, yaw, v0, goal, virtual_points, *options)
        if isinstance(result, ExpertFailure) and result.reason == "no_path":
            result = self._plan_in(
                cfg.wide_region_margin_m, start, yaw, v0, goal, virtual_points, *options
            )
        return result

    def _plan_in(
        self,
        margin: float,
        start: np.ndarray,
        yaw: float,
        v0: np.ndarray,
        goal: np.ndarray,
        virtual_points: np.ndarray | None,
        escape_m: float = 0.0,
        nearest_free_goal: bool = False,
    ) -> ExpertTrajectory | ExpertFailure:
        cfg = self.config
        origin, shape = self._region(start, goal, margin)
        clearance = self._clearance(origin, shape, virtual_points)
        blocked = clearance < cfg.radius_m + cfg.margin_m
        i_start, i_goal = self._index(start, origin, shape), self._index(goal, origin, shape)
        if blocked[i_start] and escape_m > 0:
            near = self._within(origin, shape, start, escape_m)
            blocked &= ~(near & (clearance >= clearance[i_start]))
        if blocked[i_start]:
            return ExpertFailure("start_blocked", f"start clearance {clearance[i_start]:.2f} m")
        if blocked[i_goal] and nearest_free_goal and not blocked.all():
            _, nearest = distance_transform_edt(blocked, return_indices=True)
            i_goal = tuple(int(nearest[k][i_goal]) for k in range(3))
            goal = origin + np.asarray(i_goal) * cfg.resolution_m
        if blocked[i_goal]:
            return ExpertFailure("goal_blocked", f"goal clearance {clearance[i_goal]:.2f} m")
        excess = clearance - (cfg.radius_m + cfg.margin_m)
        cost = 1.0 + cfg.clearance_weight * np.exp(-np.maximum(excess, 0.0) / cfg.clearance_scale_m)
        cost[blocked] = np.inf
        mcp = MCP_Geometric(cost, fully_connected=True)
        cumulative, _ = mcp.find_costs([i_start], [i_goal])
        if not np.isfinite(cumulative[i_goal]):
            return ExpertFailure(
                "no_path", f"goal unreachable within {margin} m of the start and goal"
            )
        cells = np.asarray(mcp.traceback(i_goal), dtype=np.float64)
        voxel_path = origin + cells * cfg.resolution_m
        voxel_path[0], voxel_path[-1] = start, goal
        path = self._smooth(self._shortcut(voxel_path, clearance, origin))
        return self._fly(path, start, yaw, v0)

    def _within(
        self, origin: np.ndarray, shape: tuple[int, int, int], point: np.ndarray, radius_m: float
    ) -> np.ndarray:
        """Voxels of the region whose centres lie within ``radius_m`` of ``point``."""
        axes = [
            origin[k] + np.arange(shape[k]) * self.config.resolution_m - point[k] for k in range(3)
        ]
        x, y, z = axes[0][:, None, None], axes[1][None, :, None], axes[2][None, None, :]
        return x**2 + y**2 + z**2 <= radius_m**2

    def _region(
        self, start: np.ndarray, goal: np.ndarray, margin: float
    ) -> tuple[np.ndarray, tuple[int, int, int]]:
        cfg = self.config
        lo_room, hi_room = self.truth.scene.bounds_array
        lo = np.maximum(np.minimum(start, goal) - margin, lo_room)
        hi = np.minimum(np.maximum(start, goal) + margin, hi_room)
        lo[2] = min(lo_room[2] + cfg.min_altitude_m, start[2], goal[2])
        hi[2] = max(min(lo_room[2] + cfg.max_altitude_m, hi_room[2]), start[2], goal[2])
        shape = tuple(int(n) for n in np.floor((hi - lo) / cfg.resolution_m).astype(int) + 1)
        return lo, shape

    def _clearance(
        self, origin: np.ndarray, shape: tuple[int, int, int], virtual: np.ndarray | None
    ) -> np.ndarray:
        """min(true signed distance, distance to the nearest virtual obstacle) per voxel [m]."""
        res = self.config.resolution_m
        clearance = box_grid_distance(self.truth.scene, origin, res, shape, CLEARANCE_HORIZON_M)
        if virtual is not None and len(virtual):
            idx = np.round((np.asarray(virtual) - origin) / res).astype(int)
            inside = np.all((idx >= 0) & (idx < np.array(shape)), axis=1)
            if inside.any():
                occupied = np.zeros(shape, dtype=bool)
                occupied[tuple(idx[inside].T)] = True
                # A virtual point marks its voxel; distances are measured from the voxel's surface.
                to_virtual = distance_transform_edt(~occupied, sampling=res) - res / 2
                clearance = np.minimum(clearance, to_virtual)
        return clearance

    def _index(
        self, point: np.ndarray, origin: np.ndarray, shape: tuple[int, int, int]
    ) -> tuple[int, int, int]:
        idx = np.clip(
            np.round((point - origin) / self.config.resolution_m).astype(int),
            0,
            np.array(shape) - 1,
        )
        return tuple(int(i) for i in idx)

    def _sample_clearance(
        self, points: np.ndarray, clearance: np.ndarray, origin: np.ndarray
    ) -> np.ndarray:
        idx = np.round((points - origin) / self.config.resolution_m).astype(int)
        idx = np.clip(idx, 0, np.array(clearance.shape) - 1)
        return clearance[tuple(idx.T)]

    def _shortcut(self, path: np.ndarray, clearance: np.ndarray, origin: np.ndarray) -> np.ndarray:
        """Greedy line-of-sight shortcuts that never bring the path closer to obstacles than the
        voxel path they replace (so the clearance preference survives the straightening)."""
        step = self.config.resolution_m / 2
        along = self._sample_clearance(path, clearance, origin)
        keep, i = [0], 0
        while i < len(path) - 1:
            j = len(path) - 1
            while j > i + 1:
                floor = float(along[i : j + 1].min())
                n = max(2, math.ceil(np.linalg.norm(path[j] - path[i]) / step) + 1)
                segment = np.linspace(path[i], path[j], n)
                if self._sample_clearance(segment, clearance, origin).min() >= floor - 1e-9:
                    break
                j -= 1
            keep.append(j)
            i = j
        return path[keep]

    def _smooth(self, path: np.ndarray) -> np.ndarray:
        """Resample every ~resolution/2 and apply a moving average of smoothing_m (ends pinned)."""
        dense = _resample(path, self.config.resolution_m / 2)
        window = round(self.config.smoothing_m / (self.config.resolution_m / 2))
        if window < 3 or len(dense) < window:
            return dense
        kernel = np.ones(window) / window
        pad = window // 2
        padded = np.concatenate(
            [np.repeat(dense[:1], pad, 0), dense, np.repeat(dense[-1:], pad, 0)]
        )
        smooth = np.stack(
            [np.convolve(padded[:, k], kernel, mode="valid")[: len(dense)] for k in range(3)],
            axis=1,
        )
        smooth[0], smooth[-1] = dense[0], dense[-1]
        # Smoothing cuts corners: keep it only where it does not come closer to true geometry.
        d_smooth = self.truth.distance(smooth)
        d_dense = self.truth.distance(dense)
        limit = self.config.radius_m + self.config.margin_m
        unsafe = (d_smooth < limit) & (d_smooth < d_dense)
        smooth[unsafe] = dense[unsafe]
        return smooth

    def _fly(
        self, path: np.ndarray, start: np.ndarray, yaw: float, v0: np.ndarray
    ) -> ExpertTrajectory | ExpertFailure:
        cfg = self.config
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
        length = float(arc[-1])
        quad = Quadrotor(
            self.vehicle,
            QuadrotorState(position=start, velocity=v0, orientation=_rpy_quaternion(0.0, 0.0, yaw)),
        )
        tangent0 = (path[min(1, len(path) - 1)] - path[0]) / max(arc[min(1, len(arc) - 1)], 1e-9)
        speed = float(np.clip(np.dot(v0, tangent0), 0.0, cfg.cruise_speed_mps))
        s = 0.0
        per_waypoint = round(cfg.dt_s / cfg.control_dt_s)
        n_steps = (cfg.horizon - 1) * per_waypoint
        positions, velocities = [quad.position], [quad.velocity]
        flown = [quad.position]
        for k in range(1, n_steps + 1):
            # Trapezoidal speed profile: accelerate to cruise, brake to stop at the goal.
            stop_speed = math.sqrt(max(2.0 * cfg.max_accel_mps2 * (length - s), 0.0))
            target_speed = min(cfg.cruise_speed_mps, stop_speed)
            accel = min(
                max((target_speed - speed) / cfg.control_dt_s, -cfg.max_accel_mps2),
                cfg.max_accel_mps2,
            )
            speed = max(speed + accel * cfg.control_dt_s, 0.0)
            s = min(s + speed * cfg.control_dt_s, length)
            point, tangent = _along(path, arc, s)
            target = TrackingTarget(
                position=point, velocity=speed * tangent, acceleration=accel * tangent, yaw=yaw
            )
            quad.advance(cfg.control_dt_s, target)
            flown.append(quad.position)
            if k % per_waypoint == 0:
                positions.append(flown[-1])
                velocities.append(quad.velocity)
        flown_clearance = float(self.truth.distance(np.asarray(flown)).min())
        if flown_clearance < cfg.radius_m:
            return ExpertFailure(
                "unsafe_flight", f"flown path came {flown_clearance:.2f} m from true geometry"
            )
        return ExpertTrajectory(
            np.asarray(positions), np.asarray(velocities), path, flown_clearance
        )


def box_grid_distance(
    scene: Scene,
    origin: np.ndarray,
    resolution: float,
    shape: tuple[int, int, int],
    horizon_m: float,
) -> np.ndarray:
    """Signed distance [m] to the room faces and boxes at voxel centres origin + index * resolution,
    float64 (nx, ny, nz), exact up to ``horizon_m`` (farther values are >= horizon_m).

    The same box distance as TrueDistanceField, evaluated box by box over a regular grid (the xy
    part once per box, z broadcast), which is an order of magnitude faster than point queries
    for the cost volume; the flown trajectory is still checked with TrueDistanceField."""
    axes = [origin[k] + np.arange(shape[k]) * resolution for k in range(3)]
    x, y, z = axes[0][:, None], axes[1][None, :], axes[2]
    lo, hi = scene.bounds_array
    room_xy = np.minimum(np.minimum(x - lo[0], hi[0] - x), np.minimum(y - lo[1], hi[1] - y))
    distance = np.minimum(room_xy[:, :, None], np.minimum(z - lo[2], hi[2] - z)[None, None, :])
    region_lo, region_hi = origin, origin + (np.asarray(shape) - 1) * resolution
    for box in scene.boxes:
        c, s = math.cos(box.yaw), math.sin(box.yaw)
        half = np.asarray(box.size) / 2
        extent = np.array(
            [abs(c) * half[0] + abs(s) * half[1], abs(s) * half[0] + abs(c) * half[1], half[2]]
        )
        gap = np.maximum(
            np.maximum(
                np.asarray(box.center) - extent - region_hi,
                region_lo - np.asarray(box.center) - extent,
            ),
            0.0,
        )
        if np.linalg.norm(gap) > horizon_m:
            continue
        dx, dy = x - box.center[0], y - box.center[1]
        qx = np.abs(c * dx + s * dy) - half[0]
        qy = np.abs(-s * dx + c * dy) - half[1]
        qz = np.abs(z - box.center[2]) - half[2]
        outside_xy = np.maximum(qx, 0.0) ** 2 + np.maximum(qy, 0.0) ** 2
        outside = np.sqrt(outside_xy[:, :, None] + (np.maximum(qz, 0.0) ** 2)[None, None, :])
        inside = np.minimum(np.maximum(np.maximum(qx, qy)[:, :, None], qz[None, None, :]), 0.0)
        np.minimum(distance, outside + inside, out=distance)
    return distance


def _resample(path: np.ndarray, spacing: float) -> np.ndarray:
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    if arc[-1] < 1e-9:
        return path[:1].copy()
    n = max(2, math.ceil(arc[-1] / spacing) + 1)
    s = np.linspace(0.0, arc[-1], n)
    return np.stack([np.interp(s, arc, path[:, k]) for k in range(3)], axis=1)


def _along(path: np.ndarray, arc: np.ndarray, s: float) -> tuple[np.ndarray, np.ndarray]:
    """Point (3,) at arc length s and the unit tangent (3,) of its segment."""
    if len(path) < 2 or arc[-1] < 1e-9:
        return path[-1].copy(), np.zeros(3)
    i = int(np.clip(np.searchsorted(arc, s, side="right") - 1, 0, len(path) - 2))
    seg = path[i + 1] - path[i]
    seg_len = max(arc[i + 1] - arc[i], 1e-9)
    t = float(np.clip((s - arc[i]) / seg_len, 0.0, 1.0))
    return path[i] + t * seg, seg / seg_len
