"""Expert trajectories: detours around glass, keep the radius from true geometry, avoid virtual
obstacles, drop impossible pairs, and come out in the ego frame from the sampled start velocity."""

import math

import numpy as np
import pytest

from trustnav_schemas.geometry import optical_pose
from trustnav_sim.expert import (
    ExpertConfig,
    ExpertFailure,
    ExpertPlanner,
    ExpertTrajectory,
    box_grid_distance,
    ego_pose,
    virtual_obstacles,
    world_to_ego,
)
from trustnav_sim.materials import Material
from trustnav_sim.scene import Box, Scene
from trustnav_sim.truth import TrueDistanceField

ROOM = ((0.0, 0.0, 0.0), (10.0, 6.0, 3.5))


def _scene(boxes: list[Box]) -> Scene:
    return Scene(name="test", bounds=ROOM, boxes=boxes, lights=[])


def _brute_force_distance(scene: Scene, points: np.ndarray) -> np.ndarray:
    """Independent signed distance to the room faces and every box (no spatial grouping)."""
    lo, hi = np.asarray(scene.bounds[0]), np.asarray(scene.bounds[1])
    d = np.min(np.concatenate([points - lo, hi - points], axis=1), axis=1)
    for box in scene.boxes:
        c, s = math.cos(box.yaw), math.sin(box.yaw)
        rel = points - np.asarray(box.center)
        local = np.stack(
            [c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1], rel[:, 2]], axis=1
        )
        q = np.abs(local) - np.asarray(box.size) / 2
        sdf = np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)
        d = np.minimum(d, sdf)
    return d


# A glass partition across the room at x = 5 with a 1.2 m gap at the +y end.
GLASS_WALL = Box(center=(5.0, 2.4, 1.75), size=(0.05, 4.8, 3.5), material=Material.GLASS)
FULL_WALL = Box(center=(5.0, 3.0, 1.75), size=(0.05, 6.0, 3.5), material=Material.GLASS)


def test_path_detours_around_glass_and_keeps_the_radius():
    scene = _scene([GLASS_WALL])
    planner = ExpertPlanner(TrueDistanceField(scene), ExpertConfig(horizon=60))
    start, goal = np.array([3.0, 2.0, 1.5]), np.array([7.0, 2.0, 1.5])
    result = planner.plan(start, 0.0, np.array([0.5, 0.0, 0.0]), goal)
    assert isinstance(result, ExpertTrajectory)
    assert result.waypoints.shape == (60, 3) and result.velocities.shape == (60, 3)
    assert np.allclose(result.waypoints[0], start)
    assert np.allclose(result.velocities[0], [0.5, 0.0, 0.0])
    # The straight line crosses the glass; the path goes through the gap at y > 4.8.
    assert result.path[:, 1].max() > 4.8
    assert np.linalg.norm(result.path[-1] - goal) < 1e-6
    clearance = _brute_force_distance(scene, result.waypoints)
    assert clearance.min() >= 0.2
    assert result.clearance_m >= 0.2
    assert (
        np.linalg.norm(np.diff(result.waypoints, axis=0), axis=1).max() <= 0.1 * 2.6
    )  # flyable speeds


def test_no_path_is_reported_not_faked():
    planner = ExpertPlanner(TrueDistanceField(_scene([FULL_WALL])))
    result = planner.plan(np.array([3.0, 2.0, 1.5]), 0.0, np.zeros(3), np.array([7.0, 2.0, 1.5]))
    assert isinstance(result, ExpertFailure) and result.reason == "no_path"
    blocked = planner.plan(np.array([3.0, 2.0, 1.5]), 0.0, np.zeros(3), np.array([5.1, 2.0, 1.5]))
    assert isinstance(blocked, ExpertFailure) and blocked.reason == "goal_blocked"


def test_unsafe_start_velocity_is_dropped():
    # Starting 0.45 m in front of a wall at 1.5 m/s towards it cannot stay 0.2 m clear.
    wall = Box(center=(4.0, 3.0, 1.75), size=(0.2, 6.0, 3.5), material=Material.DIFFUSE)
    planner = ExpertPlanner(TrueDistanceField(_scene([wall])))
    result = planner.plan(
        np.array([3.45, 3.0, 1.5]), 0.0, np.array([1.5, 0.0, 0.0]), np.array([3.0, 1.0, 1.5])
    )
    assert isinstance(result, ExpertFailure) and result.reason == "unsafe_flight"


def test_virtual_obstacles_push_the_path_away():
    scene = _scene([])
    start, goal = np.array([2.0, 3.0, 1.5]), np.array([8.0, 3.0, 1.5])
    planner = ExpertPlanner(TrueDistanceField(scene))
    free = planner.plan(start, 0.0, np.zeros(3), goal)
    # An unreliable patch straddling the straight line (e.g. glare): a column of virtual points.
    ys, zs = np.meshgrid(np.linspace(2.2, 3.8, 9), np.linspace(0.5, 2.5, 11))
    virtual = np.stack([np.full(ys.size, 5.0), ys.ravel(), zs.ravel()], axis=1)
    avoided = planner.plan(start, 0.0, np.zeros(3), goal, virtual)
    assert isinstance(free, ExpertTrajectory) and isinstance(avoided, ExpertTrajectory)
    assert np.abs(free.path[:, 1] - 3.0).max() < 0.05
    to_virtual = np.min(np.linalg.norm(avoided.path[:, None, :] - virtual[None], axis=2), axis=1)
    assert to_virtual.min() >= 0.2 + 0.15 - 0.15 / 2  # radius + margin, up to half a voxel


def test_virtual_obstacles_back_project_unreliable_pixels_before_their_surface():
    h, w = 24, 32
    fx = fy = 20.0
    cx, cy = (w - 1) / 2, (h - 1) / 2
    reliability = np.ones((h, w), np.float32)
    reliability[10:14, 14:18] = 0.1  # unreliable patch at the image centre
    depth = np.full((h, w), 4.0, np.float32)
    T = optical_pose([1.0, 2.0, 1.5], 0.0)
    points = virtual_obstacles(reliability, depth, (fx, fy, cx, cy), T, band_m=0.5, stride_px=1)
    assert len(points) == 16 * 6
    # Camera looks along +x from x = 1: points lie between 3.5 and 4 m ahead, near the axis.
    assert points[:, 0].min() >= 1.0 + 3.5 - 0.05 and points[:, 0].max() <= 1.0 + 4.0 + 1e-6
    assert np.abs(points[:, 1] - 2.0).max() < 0.5 and np.abs(points[:, 2] - 1.5).max() < 0.5
    assert len(virtual_obstacles(np.ones((h, w)), depth, (fx, fy, cx, cy), T, 0.5)) == 0


def test_ego_frame_is_yaw_aligned_with_x_along_heading():
    position, yaw = np.array([1.0, 2.0, 1.5]), math.pi / 2
    ahead = position + np.array([0.0, 3.0, 0.5])  # 3 m along the heading (+y in the world), 0.5 up
    assert np.allclose(world_to_ego(ahead, position, yaw), [3.0, 0.0, 0.5])
    T = ego_pose(position, yaw)
    assert np.allclose(T[:3, :3] @ np.array([3.0, 0.0, 0.5]) + T[:3, 3], ahead)


def test_planning_is_deterministic():
    planner = ExpertPlanner(TrueDistanceField(_scene([GLASS_WALL])))
    args = (np.array([3.0, 2.0, 1.5]), 0.3, np.array([0.3, 0.2, 0.0]), np.array([7.0, 2.0, 1.2]))
    a, b = planner.plan(*args), planner.plan(*args)
    assert np.array_equal(a.waypoints, b.waypoints)


def test_bad_config_is_rejected_with_the_field_name():
    with pytest.raises(ValueError, match="horizon"):
        ExpertConfig(horizon=0)
    with pytest.raises(ValueError, match="control_dt_s"):
        ExpertConfig(dt_s=0.1, control_dt_s=0.03)


def test_grid_distance_matches_brute_force_within_its_horizon():
    rotated = Box(center=(6.0, 3.0, 1.0), size=(1.0, 0.4, 2.0), yaw=0.7, material=Material.MIRROR)
    scene = _scene([GLASS_WALL, rotated])
    origin, shape = np.array([3.0, 1.0, 0.3]), (30, 25, 12)
    grid = box_grid_distance(scene, origin, 0.15, shape, horizon_m=1.0)
    axes = [origin[k] + np.arange(shape[k]) * 0.15 for k in range(3)]
    points = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    exact = _brute_force_distance(scene, points).reshape(shape)
    near = exact < 1.0
    assert np.abs(grid - exact)[near].max() < 1e-9
    assert np.all(grid[~near] >= 1.0 - 1e-9)
    assert (grid < 0).any()  # voxels inside the mirror are negative


def test_a_crowded_start_escapes_and_a_crowded_goal_moves_to_the_nearest_clear_voxel():
    planner = ExpertPlanner(TrueDistanceField(_scene([])))
    start, goal = np.array([2.0, 3.0, 1.5]), np.array([8.0, 3.0, 1.5])
    # virtual points 0.25 m beside the start and right on the goal (a live map's obstacles)
    beside_start = np.array([[2.0, 3.25, 1.5]])
    on_goal = np.array([[8.0, 3.0, 1.5]])
    virtual = np.concatenate([beside_start, on_goal])
    assert planner.plan(start, 0.0, np.zeros(3), goal, virtual).reason == "start_blocked"
    assert planner.plan(start, 0.0, np.zeros(3), goal, on_goal).reason == "goal_blocked"
    flown = planner.plan(
        start, 0.0, np.zeros(3), goal, virtual, escape_m=0.5, nearest_free_goal=True
    )
    assert isinstance(flown, ExpertTrajectory)
    # the start leaves without coming closer to the point beside it
    to_start_point = np.linalg.norm(flown.path - beside_start, axis=1)
    assert to_start_point.min() >= 0.25 - 0.15 / 2
    # it ends at the clear voxel nearest the crowded goal: radius + margin from the point
    end_gap = float(np.linalg.norm(flown.path[-1] - goal))
    assert 0.35 - 0.15 <= end_gap <= 0.35 + 0.15
