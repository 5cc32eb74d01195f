"""The pure planning core: schema in, Trajectory out; degraded inputs are reported, never hidden."""

import numpy as np
import pytest

from trustnav_planner.costs import EgoFrame
from trustnav_planner.plan import (
    Planner,
    PlannerConfig,
    PlanningError,
    choose_candidate,
    shift_plan,
)
from trustnav_planner.sampler import SamplerConfig
from trustnav_schemas.messages import Goal, Trajectory

from .helpers import NOW, H, goal, tiny_checkpoint
from .helpers import esdf as _esdf
from .helpers import reliability as _reliability
from .helpers import state as _state

GOAL = goal()


@pytest.fixture
def planner() -> Planner:
    config = PlannerConfig(
        sampler=SamplerConfig(num_candidates=4, steps=3, fast_steps=2, backend="eager"), seed=0
    )
    return Planner(tiny_checkpoint(), config, planner_id="p1")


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
        tiny_checkpoint(),
        PlannerConfig(
            sampler=SamplerConfig(num_candidates=2, steps=2, backend="eager"), esdf_nan="refuse"
        ),
    )
    with pytest.raises(PlanningError, match="non-finite"):
        refusing.plan(_state(), GOAL, bad, _reliability(), now_ns=NOW)


def test_plan_inside_obstacle_is_never_silent(planner: Planner) -> None:
    traj = planner.plan(_state(), GOAL, _esdf(value=-0.5), _reliability(), now_ns=NOW)
    assert traj.degraded and any("inside the vehicle radius" in w for w in traj.warnings)


def test_the_cheapest_clear_candidate_is_chosen() -> None:
    costs = np.array([1.0, 0.5, 2.0, 0.7])
    assert choose_candidate(costs, None) == 1
    # the cheapest enters an obstacle: the next cheapest that keeps the radius clear is flown
    assert choose_candidate(costs, np.array([0.2, -0.1, 0.3, 0.05])) == 3
    # none is clear: the cheapest, which the safety check then reports
    assert choose_candidate(costs, np.array([-0.2, -0.1, -0.3, -0.05])) == 1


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
