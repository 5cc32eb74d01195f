"""The pure planning core: schema in, Trajectory out; degraded inputs are reported, never hidden."""

from dataclasses import replace

import numpy as np
import pytest

from trustnav_planner.costs import EgoFrame, unreliability_cost
from trustnav_planner.plan import (
    Planner,
    PlannerConfig,
    PlanningError,
    choose_candidate,
    first_unsafe_waypoint,
    shift_plan,
    stop_short,
    terminal_approach,
    within_limits,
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
    # The untrained tiny denoiser's samples are rough: vehicle limits off, so that only the
    # inputs decide whether a plan is degraded (test_limits_... checks the limits).
    config = PlannerConfig(
        sampler=SamplerConfig(num_candidates=4, steps=3, fast_steps=2, backend="eager"),
        seed=0,
        max_speed_mps=1e3,
        max_accel_mps2=1e6,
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


def test_candidates_are_ranked_by_the_reliability_of_what_they_fly_through() -> None:
    # The image's left half (the vehicle's left) is unreliable: candidates that fly through
    # what the camera saw there cost more when the plan is chosen.
    values = np.full((6, 8), 255, np.uint8)
    values[:, :4] = 0
    rel = _reliability(values=values)
    config = PlannerConfig(
        sampler=SamplerConfig(num_candidates=8, steps=3, backend="eager"),
        seed=0,
        max_speed_mps=1e3,
        max_accel_mps2=1e6,
        w_safe=1e3,
        w_unobserved=0.0,
    )
    traj = Planner(tiny_checkpoint(), config).plan(_state(), GOAL, _esdf(), rel, now_ns=NOW)
    safe = unreliability_cost(
        traj.candidates,
        rel.as_float(),
        rel.intrinsics.focal_centre(),
        rel.T_world_camera.matrix(),
    )
    assert safe.max() - safe.min() > 0.1  # the candidates differ, so the choice is tested
    assert traj.chosen == int(np.argmin(safe))
    assert traj.cost_terms["safe"] == pytest.approx(safe[traj.chosen])
    assert traj.candidate_costs[traj.chosen] == pytest.approx(traj.cost_terms["score"], rel=1e-6)
    assert not traj.degraded

    unscored = Planner(tiny_checkpoint(), replace(config, w_safe=0.0))
    assert "safe" not in unscored.plan(_state(), GOAL, _esdf(), rel, now_ns=NOW).cost_terms


def test_a_reliability_map_without_camera_geometry_is_reported(planner: Planner) -> None:
    traj = planner.plan(_state(), GOAL, _esdf(), _reliability(geometry=False), now_ns=NOW)
    assert traj.degraded and "safe" not in traj.cost_terms
    assert traj.warnings == [
        "reliability map carries no camera geometry: candidates not scored on it"
    ]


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
    # a margin beyond the radius is preferred; without one that keeps it, the radius suffices
    assert choose_candidate(costs, np.array([0.2, 0.3, 0.3, 0.05]), margin_m=0.1) == 1
    assert choose_candidate(costs, np.array([0.2, -0.1, 0.3, 0.05]), margin_m=0.1) == 0
    assert choose_candidate(costs, np.array([0.05, -0.1, 0.02, 0.04]), margin_m=0.1) == 3


def test_candidates_in_observed_space_come_first_among_the_clear_ones() -> None:
    costs = np.array([1.0, 0.5, 2.0])
    clear = np.array([0.3, 0.3, 0.05])
    seen = np.array([False, False, True])
    # the cheapest two run into space nobody has looked at: the seen one is flown
    assert choose_candidate(costs, clear, 0.1, None, seen) == 2
    # but never a colliding one for being seen
    assert choose_candidate(costs, np.array([0.3, 0.3, -0.1]), 0.1, None, seen) == 1
    assert choose_candidate(costs, clear, 0.1, None, None) == 1


def test_the_share_of_a_plan_in_unobserved_space_is_measured_and_reported(
    planner: Planner,
) -> None:
    esdf = _esdf()
    traj = planner.plan(_state(), GOAL, esdf, _reliability(), now_ns=NOW)
    assert traj.cost_terms["unobserved_share"] == 0.0
    blind = esdf.model_copy(update={"observed": np.zeros_like(esdf.observed)})
    traj = planner.plan(_state(), GOAL, blind, _reliability(), now_ns=NOW)
    # every waypoint beyond the grace distance of the start is unseen
    far = np.linalg.norm(traj.waypoints - traj.waypoints[0], axis=1) > 0.6
    assert traj.cost_terms["unobserved_share"] == pytest.approx(far.mean(), abs=1 / H)
    assert 0.0 < traj.cost_terms["unobserved_share"] <= 1.0
    with pytest.raises(ValueError, match="max_unobserved_share"):
        PlannerConfig(max_unobserved_share=1.5)


def test_a_geofence_joins_the_hard_layer(planner: Planner) -> None:
    # The map is free everywhere; a fence face 0.1 m to the vehicle's side is an obstacle that
    # every candidate starts inside the radius of, which the plan must report.
    traj = planner.plan(_state(), GOAL, _esdf(), _reliability(), now_ns=NOW)
    assert not traj.degraded
    x, y, _ = _state().pose.position
    fenced = Planner(
        planner.checkpoint,
        replace(
            planner.config, geofence_min=(x - 5, y - 0.1, 0.0), geofence_max=(x + 5, y + 5, 3.0)
        ),
    )
    traj = fenced.plan(_state(), GOAL, _esdf(), _reliability(), now_ns=NOW)
    assert any("inside the vehicle radius" in w for w in traj.warnings)
    with pytest.raises(ValueError, match="together"):
        PlannerConfig(geofence_min=(0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="min < max"):
        PlannerConfig(geofence_min=(0.0, 0.0, 0.0), geofence_max=(1.0, 0.0, 1.0))


def test_the_route_searches_the_map_with_the_geofence_in_it(
    planner: Planner, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Beyond a room's wall the map knows nothing (free): a route through there leads the vehicle
    # round the outside of the room, into the wall.
    import trustnav_planner.plan as plan_module

    seen = {}

    def spy(hard, origin, resolution_m, *args, **kwargs):
        seen["hard"], seen["origin"] = hard, np.asarray(origin)
        return None

    monkeypatch.setattr(plan_module, "route_subgoal", spy)
    x, y, _ = _state().pose.position
    fence = {"geofence_min": (x - 5, y - 1.0, 0.0), "geofence_max": (x + 5, y + 5, 3.0)}
    routed = Planner(planner.checkpoint, replace(planner.config, route_subgoals=True, **fence))
    routed.plan(_state(), GOAL, _esdf(), _reliability(), now_ns=NOW)

    def row(world_y: float) -> int:
        return round((world_y - seen["origin"][1]) / 0.1)

    assert seen["hard"][:, row(y - 1.5)].max() < 0  # outside the fence: an obstacle
    assert seen["hard"][:, row(y - 0.5), 10].min() == pytest.approx(0.5, abs=1e-5)
    assert seen["hard"][:, row(y + 1.0), 10].min() == pytest.approx(1.0, abs=1e-5)


def test_flyable_candidates_come_first_and_an_unflyable_plan_is_reported() -> None:
    costs = np.array([1.0, 0.5, 2.0])
    clear = np.array([0.3, 0.3, 0.3])
    assert choose_candidate(costs, clear, 0.1, np.array([True, False, True])) == 0
    # none flyable: the cheapest clear one, flagged by the planner
    assert choose_candidate(costs, clear, 0.1, np.array([False, False, False])) == 1
    # a colliding flyable candidate is not preferred to a clear unflyable one
    assert (
        choose_candidate(costs, np.array([-0.1, 0.3, -0.2]), 0.1, np.array([True, False, True]))
        == 1
    )
    line = np.linspace([0.0, 0.0, 0.0], [3.1, 0.0, 0.0], 32)[None]  # 1 m/s
    assert within_limits(line, 0.1, 3.0, 6.0).tolist() == [True]
    assert within_limits(line * 4, 0.1, 3.0, 6.0).tolist() == [False]  # 4 m/s
    strict = Planner(
        tiny_checkpoint(),
        PlannerConfig(
            sampler=SamplerConfig(num_candidates=2, steps=2, backend="eager"),
            seed=0,
            max_speed_mps=1e-3,
        ),
    )
    traj = strict.plan(_state(), GOAL, _esdf(), _reliability(), now_ns=NOW)
    assert traj.degraded and any("gateway will refuse" in w for w in traj.warnings)


def test_a_plan_stops_short_before_its_first_unsafe_waypoint() -> None:
    dt = 0.1
    line = np.linspace([0.0, 0.0, 1.5], [4.65, 0.0, 1.5], 32)  # 1.5 m/s along x
    clearance = np.where(line[:, 0] > 3.0, -0.1, 0.4)  # a wall's radius from x = 3 m on
    unsafe = first_unsafe_waypoint(line, clearance, dt, 3.0, 6.0)
    assert unsafe == 21 and line[unsafe - 1, 0] <= 3.0 < line[unsafe, 0]
    stopped = stop_short(line, unsafe, dt, 2.5)
    assert stopped.shape == line.shape
    # never past the last safe waypoint, at rest there, within the limits on the way
    assert stopped[:, 0].max() == pytest.approx(line[unsafe - 1, 0])
    np.testing.assert_allclose(stopped[-5:], np.repeat(line[unsafe - 1][None], 5, 0))
    assert within_limits(stopped[None], dt, 3.0, 6.0).tolist() == [True]
    decel = -np.diff(stopped[:, 0], 2) / dt**2
    assert decel.max() <= 2.5 + 1e-6
    # the original timing until braking must start
    np.testing.assert_allclose(stopped[:10], line[:10])
    # speed and acceleration count too; a clear, flyable plan has no unsafe waypoint
    fast = line * np.array([4.0, 1.0, 1.0])  # 6 m/s
    assert first_unsafe_waypoint(fast, None, dt, 3.0, 6.0) == 1
    assert first_unsafe_waypoint(line, np.full(32, 0.4), dt, 3.0, 6.0) is None


def test_the_planner_stops_short_where_every_candidate_runs_into_an_obstacle(
    planner: Planner,
) -> None:
    esdf = _esdf()
    shape = esdf.hard.shape
    centres = np.asarray(esdf.origin) + np.stack(np.indices(shape), -1) * esdf.resolution_m
    near = np.linalg.norm(centres - np.array([1.0, 2.0, 1.5]), axis=-1) < 1.0
    # clear within 1 m of the vehicle, an obstacle everywhere beyond
    esdf = esdf.model_copy(update={"hard": np.where(near, 1.0, -0.5).astype(np.float16)})
    traj = planner.plan(_state(), GOAL, esdf, _reliability(), now_ns=NOW)
    assert any("stops short" in w for w in traj.warnings)
    assert not any("inside the vehicle radius" in w for w in traj.warnings)
    assert np.linalg.norm(traj.waypoints - np.array([1.0, 2.0, 1.5]), axis=1).max() < 1.0
    np.testing.assert_allclose(traj.waypoints[-1], traj.waypoints[-2], atol=1e-6)
    off = Planner(tiny_checkpoint(), replace(planner.config, stop_short=False))
    traj = off.plan(_state(), GOAL, esdf, _reliability(), now_ns=NOW)
    assert any("inside the vehicle radius" in w for w in traj.warnings)


def test_terminal_approach_comes_to_rest_on_the_goal() -> None:
    start, v0, goal_xyz = (
        np.array([0.0, 0.0, 1.5]),
        np.array([0.5, 0.2, 0.0]),
        np.array([1.0, 0.5, 1.5]),
    )
    path = terminal_approach(start, v0, goal_xyz, horizon=32, dt_s=0.1, speed_mps=0.6)
    assert path.shape == (32, 3)
    np.testing.assert_allclose(path[0], start)
    np.testing.assert_allclose((path[1] - path[0]) / 0.1, v0, atol=0.05)  # leaves at v0
    np.testing.assert_allclose(path[-1], goal_xyz, atol=1e-9)  # at rest on the goal
    np.testing.assert_allclose(path[-3:], np.repeat(goal_xyz[None], 3, 0), atol=1e-9)
    # a goal beyond the horizon's reach is approached but not reached
    far = terminal_approach(start, np.zeros(3), np.array([9.0, 0.0, 1.5]), 32, 0.1, 0.6)
    assert 0 < far[-1, 0] <= 9.0


def test_a_near_goal_gets_the_terminal_candidate(planner: Planner) -> None:
    near = Goal(stamp_ns=NOW, goal_id=9, position=(1.8, 2.3, 1.5))  # 0.85 m from the vehicle
    traj = planner.plan(_state(), near, _esdf(), _reliability(), now_ns=NOW)
    assert traj.candidates.shape == (5, H, 3)  # K = 4 sampled + the approach
    far = planner.plan(_state(), GOAL, _esdf(), _reliability(), now_ns=NOW)
    assert far.candidates.shape == (4, H, 3)


def test_a_goal_behind_the_vehicle_gets_a_turning_candidate(planner: Planner) -> None:
    assert planner.config.turn_toward_goal_deg == 0.0  # off by default
    planner.config = replace(planner.config, turn_toward_goal_deg=60.0)
    behind = Goal(stamp_ns=NOW, goal_id=10, position=(-3.0, 2.0, 1.5))  # 4 m behind, yaw 0
    traj = planner.plan(_state(yaw=0.0), behind, _esdf(), _reliability(), now_ns=NOW)
    assert traj.candidates.shape == (5, H, 3)  # K = 4 sampled + the turn
    turn = traj.candidates[-1].astype(np.float64)
    np.testing.assert_allclose(turn[0], [1.0, 2.0, 1.5], atol=1e-5)
    np.testing.assert_allclose(turn[-1], [1.0 - planner.config.turn_step_m, 2.0, 1.5], atol=1e-5)
    assert traj.candidate_costs.shape == (5,) and np.isfinite(traj.candidate_costs).all()
    ahead = Goal(stamp_ns=NOW, goal_id=11, position=(5.0, 2.5, 1.5))  # 7 deg off the heading
    plan_ahead = planner.plan(_state(yaw=0.0), ahead, _esdf(), _reliability(), now_ns=NOW)
    assert plan_ahead.candidates.shape == (4, H, 3)
    # Not to a vehicle under way (a move to rest from speed overshoots), nor where the map has
    # not observed the way (the camera looks elsewhere).
    moving = _state(yaw=0.0).model_copy(update={"velocity": (0.0, 1.0, 0.0)})
    plan_moving = planner.plan(moving, behind, _esdf(), _reliability(), now_ns=NOW)
    assert plan_moving.candidates.shape == (4, H, 3)
    unseen = _esdf().model_copy(update={"observed": np.zeros((80, 80, 30), np.uint8)})
    plan_unseen = planner.plan(_state(yaw=0.0), behind, unseen, _reliability(), now_ns=NOW)
    assert plan_unseen.candidates.shape == (4, H, 3)
    planner.config = replace(planner.config, turn_toward_goal_deg=0.0)
    plan_off = planner.plan(_state(yaw=0.0), behind, _esdf(), _reliability(), now_ns=NOW)
    assert plan_off.candidates.shape == (4, H, 3)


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


def test_the_limits_default_to_the_contracts_vehicle_limits() -> None:
    from trustnav_schemas.vehicle import MAX_ACCEL_MPS2, MAX_SPEED_MPS

    config = PlannerConfig()
    assert (config.max_speed_mps, config.max_accel_mps2) == (MAX_SPEED_MPS, MAX_ACCEL_MPS2)
