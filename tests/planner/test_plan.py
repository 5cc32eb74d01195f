"""The pure planning core: schema in, Trajectory out; degraded inputs are reported, never hidden."""

import numpy as np
import pytest
import torch

from trustnav_planner.checkpoint import PlannerCheckpoint
from trustnav_planner.model import ConditionalUnet1D, DenoiserConfig
from trustnav_planner.plan import Planner, PlannerConfig, PlanningError, shift_plan
from trustnav_planner.representation import Normalizer
from trustnav_planner.sampler import NoiseScheduleConfig, SamplerConfig
from trustnav_schemas.geometry import Pose, quaternion_from_yaw
from trustnav_schemas.messages import EsdfMap, Goal, ReliabilityMap, Trajectory, VehicleState

NOW = 1_700_000_000_000_000_000
H = 16


def _checkpoint() -> PlannerCheckpoint:
    torch.manual_seed(0)
    cfg = DenoiserConfig(
        horizon=H,
        down_dims=(8, 16),
        n_groups=4,
        time_embed_dim=8,
        cond_embed_dim=8,
        attention_heads=2,
        n_image_tokens=6,
        image_token_dim=16,
        n_reliability_tokens=4,
        reliability_token_dim=4,
    )
    lines = np.stack([np.linspace(0, 1, H)[:, None] * np.array([3.0, y, 0.2]) for y in (-1.0, 1.0)])
    return PlannerCheckpoint(
        ConditionalUnet1D(cfg),
        Normalizer.fit(lines, "ego"),
        NoiseScheduleConfig(num_train_timesteps=20),
        {"model_id": "test"},
    )


@pytest.fixture
def planner() -> Planner:
    return Planner(
        _checkpoint(),
        PlannerConfig(sampler=SamplerConfig(num_candidates=4, steps=3, fast_steps=2), seed=0),
        planner_id="p1",
    )


def _state(stamp=NOW, yaw=0.3) -> VehicleState:
    s = VehicleState.example()
    return s.model_copy(
        update={
            "stamp_ns": stamp,
            "pose": Pose(position=(1.0, 2.0, 1.5), orientation=quaternion_from_yaw(yaw)),
        }
    )


def _esdf(value=2.0, stamp=NOW) -> EsdfMap:
    shape = (80, 80, 30)
    return EsdfMap(
        stamp_ns=stamp,
        source_frame_id=1,
        origin=(-3.0, -2.0, 0.0),
        resolution_m=0.1,
        truncation_m=2.0,
        hard=np.full(shape, value, np.float16),
        soft=np.full(shape, 2.0, np.float16),
        observed=np.ones(shape, np.uint8),
        used_reliability=True,
    )


def _reliability(stamp=NOW) -> ReliabilityMap:
    return ReliabilityMap(
        stamp_ns=stamp,
        camera="c",
        source_frame_id=1,
        source_stamp_ns=stamp,
        reliability=np.full((6, 8), 200, np.uint8),
        image_tokens=np.zeros((6, 16), np.float16),
        image_token_grid=(2, 3),
        reliability_tokens=np.ones((4, 4), np.float16),
        reliability_token_grid=(2, 2),
        model_id="r",
    )


GOAL = Goal(stamp_ns=NOW, goal_id=7, position=(3.0, 2.5, 1.5))


def test_plan_with_fresh_inputs(planner: Planner) -> None:
    traj = planner.plan(_state(), GOAL, _esdf(), _reliability(), now_ns=NOW)
    assert isinstance(traj, Trajectory)
    assert traj.waypoints.shape == (H, 3) and traj.candidates.shape == (4, H, 3)
    assert traj.candidate_costs[traj.chosen] == traj.candidate_costs.min()
    assert not traj.degraded and traj.warnings == []
    assert traj.inputs == {"state": NOW, "goal": NOW, "esdf": NOW, "reliability": NOW}
    assert traj.planner == "p1" and traj.goal_id == 7 and traj.dt_s == pytest.approx(0.1)
    np.testing.assert_allclose(traj.waypoints, traj.candidates[traj.chosen])
    # ego -> world: the candidates are placed around the vehicle, not around the world origin
    assert np.linalg.norm(traj.waypoints[0] - np.array([1.0, 2.0, 1.5])) < 2.0


def test_missing_stale_and_corrupted_inputs_are_reported(planner: Planner) -> None:
    traj = planner.plan(_state(stamp=NOW - 2_000_000_000), GOAL, None, None, now_ns=NOW)
    assert traj.degraded
    text = " ".join(traj.warnings)
    assert (
        "no ESDF" in text and "no reliability map" in text and "vehicle state is 2.00 s old" in text
    )
    bad = _esdf()
    hard = bad.hard.copy()
    hard[10:20] = np.nan
    bad = bad.model_copy(update={"hard": hard})
    traj = planner.plan(_state(), GOAL, bad, _reliability(), now_ns=NOW)
    assert traj.degraded and any("non-finite" in w for w in traj.warnings)
    refusing = Planner(
        _checkpoint(),
        PlannerConfig(sampler=SamplerConfig(num_candidates=2, steps=2), esdf_nan="refuse"),
    )
    with pytest.raises(PlanningError, match="non-finite"):
        refusing.plan(_state(), GOAL, bad, _reliability(), now_ns=NOW)


def test_plan_inside_obstacle_is_never_silent(planner: Planner) -> None:
    traj = planner.plan(_state(), GOAL, _esdf(value=-0.5), _reliability(), now_ns=NOW)
    assert traj.degraded and any("inside the vehicle radius" in w for w in traj.warnings)


def test_far_goal_is_clipped_to_a_subgoal(planner: Planner) -> None:
    far = Goal(stamp_ns=NOW, goal_id=8, position=(1e300, 2.0, 1.5))
    traj = planner.plan(_state(yaw=0.0), far, _esdf(), _reliability(), now_ns=NOW)
    assert traj.cost_terms["subgoal_distance_m"] == pytest.approx(3.5)
    assert traj.cost_terms["goal_distance_m"] > 1e299


def test_mismatched_tokens_fall_back_with_a_warning(planner: Planner) -> None:
    rel = _reliability().model_copy(update={"image_tokens": np.zeros((6, 5), np.float16)})
    traj = planner.plan(_state(), GOAL, _esdf(), rel, now_ns=NOW)
    assert traj.degraded and any("do not fit" in w for w in traj.warnings)


def test_shift_plan_and_warm_start(planner: Planner) -> None:
    first = planner.plan(_state(), GOAL, _esdf(), _reliability(), now_ns=NOW)
    frame_state = _state(stamp=NOW + 100_000_000)
    from trustnav_planner.costs import EgoFrame

    frame = EgoFrame(frame_state.pose.position, frame_state.pose.yaw())
    shifted = shift_plan(first, NOW + 100_000_000, frame, H, 0.1)
    world = frame.to_world(shifted)
    np.testing.assert_allclose(world[:-1], first.waypoints[1:], atol=1e-4)
    np.testing.assert_allclose(world[-1], first.waypoints[-1], atol=1e-4)  # held past the end
    assert shift_plan(first, NOW + 10_000_000_000, frame, H, 0.1) is None
    second = planner.plan(
        frame_state, GOAL, _esdf(), _reliability(), now_ns=NOW + 100_000_000, previous=first
    )
    assert second.waypoints.shape == (H, 3)
    assert planner.sampler.timesteps(fast=True, warm=True)[0] < 19
