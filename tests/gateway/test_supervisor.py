"""Every supervisor rule on the pure core: accept, stale -> brake, reject with reasons, link, idle,
plans through occupied voxels."""

import numpy as np
import pytest

from trustnav_gateway.occupancy import OccupancyGrid, first_occupied
from trustnav_gateway.setpoints import Plan
from trustnav_gateway.supervisor import Supervisor, SupervisorConfig, VehicleSnapshot, check_plan

from .conftest import cell, esdf_map, wall_x

S = 1_000_000_000  # ns per s
T0 = 1_000 * S


def line(stamp_ns=T0, start=(0.0, 0.0, 1.5), speed=1.0, n=21, dt=0.1):
    t = np.arange(n)[:, None] * dt
    return Plan.from_arrays(stamp_ns, dt, np.array(start) + t * [speed, 0.0, 0.0], None)


def flying(position=(0.0, 0.0, 1.5), velocity=(0.0, 0.0, 0.0), **overrides):
    values = dict(connected=True, armed=True, mode="GUIDED", flying=True)
    values.update(overrides)
    return VehicleSnapshot(np.array(position, float), np.array(velocity, float), **values)


def decisions(supervisor):
    return [(e.decision, e.reason) for e in supervisor.drain_events()]


def test_fresh_plan_is_tracked_then_goes_stale_and_brakes_to_the_stopping_point():
    sup = Supervisor()
    assert sup.offer(line(), T0, flying())
    decision = sup.step(T0 + S // 10, flying())
    assert decision.action == "track" and decision.status == "tracking"
    assert np.allclose(decision.sample.position, (0.1, 0.0, 1.5))
    assert [d for d, _ in decisions(sup)] == ["accept", "resume"]
    # 0.6 s after the stamp, with no newer plan: brake, hold where a 2.5 m/s^2 stop ends.
    moving = flying(position=(0.6, 0.0, 1.5), velocity=(1.0, 0.0, 0.0))
    decision = sup.step(T0 + 6 * S // 10, moving)
    assert decision.action == "hold"
    assert decision.status.startswith("holding: stale plan: 0.60 s old")
    assert np.allclose(decision.hold_position, (0.6 + 1 / 5, 0.0, 1.5))  # v^2 / (2 * 2.5)
    assert decisions(sup) == [("brake", "stale plan: 0.60 s old (limit 0.5 s)")]
    # The hold point stays put while the vehicle slows down.
    later = sup.step(T0 + S, flying(position=(0.7, 0.0, 1.5)))
    assert np.allclose(later.hold_position, decision.hold_position)
    assert sup.counters["safety_brake"] == 1


def test_no_plan_holds_where_the_vehicle_stops():
    sup = Supervisor()
    decision = sup.step(T0, flying(position=(1.0, 2.0, 1.0)))
    assert decision.action == "hold" and decision.status == "holding: no plan"
    assert np.allclose(decision.hold_position, (1.0, 2.0, 1.0))
    assert decisions(sup)[0][0] == "hold"


@pytest.mark.parametrize(
    ("plan", "expected"),
    [
        (line(start=(18.5, 0.0, 1.5), speed=1.0), "outside the geofence"),
        (line(speed=4.0), "speed 4.00 m/s at waypoint"),
        (line(start=(2.0, 0.0, 1.5)), "starts 2.00 m from the vehicle (jump limit 1.0 m)"),
        (line(stamp_ns=T0 + S), "stamped 1.00 s in the future"),
        (line(stamp_ns=T0 - S), "already 1.00 s old on arrival"),
    ],
)
def test_bad_plans_are_rejected_with_the_reason_and_the_vehicle_holds(plan, expected):
    sup = Supervisor()
    vehicle = flying(position=tuple(plan.waypoints[0]) if "jump" not in expected else (0, 0, 1.5))
    assert not sup.offer(plan, T0, vehicle)
    (decision, reason), *_ = decisions(sup)
    assert decision == "reject" and expected in reason
    held = sup.step(T0, vehicle)
    assert held.action == "hold" and expected in held.status
    assert sup.counters["plans_rejected"] == 1


def test_acceleration_and_nan_checks():
    t = np.arange(11)[:, None] * 0.1
    zigzag = np.full((11, 3), 1.5)
    zigzag[:, 0] = 0.0
    zigzag[:, 1] = 0.3 * (-1.0) ** np.arange(11)  # 0.3 m side steps every 0.1 s
    reasons = check_plan(Plan.from_arrays(T0, 0.1, zigzag, None), T0, None, SupervisorConfig())
    assert any("acceleration" in r for r in reasons)
    # Defence in depth: the contract already refuses NaN at decode time, the core checks again.
    holes = np.array(np.hstack([t, 0 * t, 0 * t + 1.5]))
    holes[4, 1] = np.nan
    reasons = check_plan(Plan.from_arrays(T0, 0.1, holes, None), T0, None, SupervisorConfig())
    assert len(reasons) == 1 and reasons[0].startswith("non-finite values (NaN/inf) at waypoints")
    assert "4" in reasons[0]


def test_a_reject_while_tracking_drops_the_plan_and_a_good_plan_resumes():
    sup = Supervisor()
    sup.offer(line(), T0, flying())
    assert sup.step(T0, flying()).action == "track"
    sup.reject("undecodable trajectory: waypoints contain NaN", T0 + S // 20, None)
    decision = sup.step(T0 + S // 10, flying())
    assert decision.action == "hold" and "undecodable" in decision.status
    assert sup.offer(line(stamp_ns=T0 + S // 5), T0 + S // 5, flying())
    assert sup.step(T0 + S // 5, flying()).action == "track"


def test_link_lost_then_recovered_holds_and_says_so():
    sup = Supervisor()
    sup.offer(line(), T0, flying())
    assert sup.step(T0, flying()).action == "track"
    lost = sup.step(T0 + S // 10, flying(connected=False))
    assert lost.action == "none" and lost.status.startswith("link lost")
    decisions(sup)
    # Back: hold for link_recovery_hold_s even though a fresh plan is on offer.
    back = sup.step(T0 + 2 * S, flying(position=(0.3, 0.0, 1.5)))
    assert back.action == "hold" and back.status == "holding: link recovered"
    assert decisions(sup)[0][0] == "hold"
    sup.offer(line(stamp_ns=T0 + 2 * S, start=(0.3, 0.0, 1.5)), T0 + 2 * S, flying())
    assert sup.step(T0 + 2 * S + S // 2, flying(position=(0.3, 0, 1.5))).action == "hold"
    sup.offer(
        line(stamp_ns=T0 + 3 * S + S // 10, start=(0.3, 0, 1.5)), T0 + 3 * S + S // 10, flying()
    )
    assert sup.step(T0 + 3 * S + S // 10, flying(position=(0.3, 0, 1.5))).action == "track"


@pytest.mark.parametrize(
    ("overrides", "status"),
    [
        ({"armed": False}, "idle: disarmed"),
        ({"mode": "LAND"}, "idle: mode LAND"),
        ({"flying": False}, "idle: on the ground, taking off or landing"),
    ],
)
def test_no_setpoints_unless_armed_guided_and_flying(overrides, status):
    sup = Supervisor()
    sup.offer(line(), T0, flying())
    decision = sup.step(T0, flying(**overrides))
    assert decision.action == "none" and decision.status == status
    assert sup.plan is None


def test_commanded_hold_is_latched_until_released():
    sup = Supervisor()
    sup.command_hold(T0)
    assert not sup.offer(line(), T0, flying())
    assert sup.counters["plans_ignored_while_held"] == 1
    assert sup.step(T0, flying()).status == "holding: commanded"
    sup.release_hold()
    assert sup.offer(line(stamp_ns=T0 + S // 10), T0 + S // 10, flying())
    assert sup.step(T0 + S // 10, flying()).action == "track"


def test_tracking_error_brakes():
    sup = Supervisor()
    sup.offer(line(), T0, flying())
    decision = sup.step(T0 + S // 10, flying(position=(0.1, 2.5, 1.5)))
    assert decision.action == "hold" and "tracking error 2.50 m" in decision.status


def test_config_rejects_bad_values():
    with pytest.raises(ValueError, match="stale_after_s"):
        SupervisorConfig(stale_after_s=0.0)
    with pytest.raises(ValueError, match="geofence_min"):
        SupervisorConfig(geofence_min=(0.0, 0.0, 5.0), geofence_max=(1.0, 1.0, 1.0))


def test_before_the_first_heartbeat_it_waits_without_a_link_lost_hold():
    sup = Supervisor()
    assert sup.step(T0, flying(connected=False)).status == "waiting for the vehicle's heartbeat"
    assert sup.step(T0 + S, flying()).status == "holding: no plan"
    assert [d for d, _ in decisions(sup)] == ["hold"]


def test_a_stale_position_estimate_brakes_once_and_holds():
    sup = Supervisor()
    sup.offer(line(), T0, flying())
    assert sup.step(T0, flying()).action == "track"
    decisions(sup)
    stale = flying(position_age_s=0.8)
    first = sup.step(T0 + S // 10, stale)
    second = sup.step(T0 + S // 5, stale)
    assert first.action == second.action == "hold"
    assert first.status == "holding: position estimate older than 0.5 s"
    assert np.allclose(first.hold_position, second.hold_position)
    assert [d for d, _ in decisions(sup)] == ["brake"]


# -- the occupied-voxel rule --------------------------------------------------------------------


def fast_line(stamp_ns=T0, start=(0.0, 0.0, 1.5), speed=2.5, n=9, dt=0.1):
    """Waypoints 0.25 m apart along +x: 2.5 voxels of the test grid between two waypoints."""
    return line(stamp_ns=stamp_ns, start=start, speed=speed, n=n, dt=dt)


def test_a_plan_through_a_wall_is_refused_with_where_and_the_vehicle_holds():
    sup = Supervisor()
    sup.offer_map(esdf_map(T0, [(wall_x(1.0), -0.1)]), T0, flying())
    assert not sup.offer(line(), T0, flying())
    (decision, reason), *_ = decisions(sup)
    assert decision == "reject"
    # The first occupied sample is just inside the wall's cell (x >= 0.95), before waypoint 10.
    assert "enters an occupied voxel between waypoints 9 and 10 (0.96, 0.00, 1.50)" in reason
    assert "hard distance -0.10 m <= clearance 0.00 m" in reason
    assert "no previous plan: holding" in reason
    held = sup.step(T0, flying())
    assert held.action == "hold" and "enters an occupied voxel" in held.status
    assert np.allclose(held.hold_position, (0.0, 0.0, 1.5))
    assert sup.counters["plans_refused_occupied"] == 1 and sup.counters["plans_rejected"] == 1
    # The same plan with the wall behind the goal flies.
    sup.offer_map(esdf_map(T0, [(wall_x(2.5), -0.1)]), T0, flying())
    assert sup.offer(line(), T0, flying())
    assert decisions(sup)[-1] == ("accept", "within limits; clear of the map")


def test_a_thin_wall_between_two_waypoints_is_caught():
    plan = fast_line()
    esdf = esdf_map(T0, [(wall_x(0.6), 0.0)])  # one voxel thick, reading 0 like a mapped shell
    # Neither waypoint next to it (0.5, 0.75) lies in the wall: only the path between them does.
    assert first_occupied(OccupancyGrid.from_map(esdf), plan.waypoints) is None
    sup = Supervisor()
    sup.offer_map(esdf, T0, flying())
    assert not sup.offer(plan, T0, flying())
    reason = decisions(sup)[0][1]
    assert "between waypoints 2 and 3" in reason and "hard distance 0.00 m" in reason


def test_a_plan_leaving_an_obstacle_the_vehicle_sits_in_is_accepted_but_not_one_going_deeper():
    # Occupied up to x = 0.15 (a virtual obstacle beside glass, say); the vehicle is at x = 0.
    esdf = esdf_map(T0, [(wall_x(-1.5, 0.1), -0.1)])
    sup = Supervisor()
    sup.offer_map(esdf, T0, flying())
    assert sup.offer(line(), T0, flying())  # out along +x: inside for the first 0.15 m only
    assert sup.step(T0, flying()).action == "track"
    decisions(sup)
    into = line(stamp_ns=T0 + S // 10, speed=-1.0)
    assert not sup.offer(into, T0 + S // 10, flying())
    (decision, reason), *_ = decisions(sup)
    assert decision == "reject" and "still flying the previous plan" in reason
    assert "between waypoints 2 and 3 (-0.21, 0.00, 1.50)" in reason  # past the 0.2 m radius
    assert sup.step(T0 + S // 10, flying(position=(0.1, 0.0, 1.5))).action == "track"
    # Without the escape radius the way out is refused too.
    strict = Supervisor(SupervisorConfig(escape_radius_m=0.0))
    strict.offer_map(esdf, T0, flying())
    assert not strict.offer(line(), T0, flying())
    assert "enters an occupied voxel at waypoint 0 (0.00, 0.00, 1.50)" in decisions(strict)[0][1]


def test_a_refused_plan_does_not_keep_a_stale_previous_plan():
    sup = Supervisor()
    sup.offer_map(esdf_map(T0, [(wall_x(1.0), -0.1)]), T0, flying())
    assert sup.offer(line(start=(-0.6, 0.0, 1.5), speed=0.5), T0, flying(position=(-0.6, 0, 1.5)))
    late = T0 + 6 * S // 10
    assert not sup.offer(line(stamp_ns=late, start=(-0.3, 0.0, 1.5)), late, flying((-0.3, 0, 1.5)))
    assert "the previous plan is stale: holding" in decisions(sup)[-1][1]
    assert sup.plan is None and sup.step(late, flying((-0.3, 0, 1.5))).action == "hold"


def test_a_stale_or_missing_map_does_not_refuse_and_is_reported_once():
    sup = Supervisor()
    assert sup.occupancy == "off: no map"
    assert sup.offer(line(), T0, flying())
    assert decisions(sup)[0][1] == "within limits; occupancy not checked (off: no map)"
    sup.offer_map(esdf_map(T0 - 5 * S // 2, [(wall_x(1.0), -0.1)]), T0, flying())  # 2.5 s old
    assert sup.occupancy == "off: map older than 2.0 s"
    for k in range(5):
        assert sup.step(T0 + k * S // 20, flying()).action == "track"
    assert sup.offer(line(stamp_ns=T0 + S // 4), T0 + S // 4, flying())
    assert "occupancy not checked (off: map older than 2.0 s)" in decisions(sup)[-1][1]
    assert sup.counters["occupancy_check_off"] == 2  # no map, then the old map: once each
    # A fresh map turns the check on, and the flown plan stops at once.
    sup.offer_map(esdf_map(T0 + S // 4, [(wall_x(1.0), -0.1)]), T0 + S // 4, flying())
    assert sup.occupancy == "on" and sup.plan is None
    # ... and it goes off again once the map is older than max_map_age_s.
    sup.step(T0 + S // 4 + 21 * S // 10, flying())
    assert sup.occupancy == "off: map older than 2.0 s"
    assert sup.counters["occupancy_check_off"] == 3


def test_nan_voxels_refuse_a_plan():
    sup = Supervisor()
    sup.offer_map(esdf_map(T0, [((cell(1.0), cell(0.0, 1), cell(1.5, 2)), np.nan)]), T0, flying())
    assert not sup.offer(line(), T0, flying())
    reason = decisions(sup)[0][1]
    assert "(1.00, 0.00, 1.50)" in reason or "(0.96, 0.00, 1.50)" in reason
    assert "non-finite voxel (nan) counts as occupied" in reason


def test_a_new_map_rechecks_the_flown_plan_from_now_on():
    sup = Supervisor()
    sup.offer_map(esdf_map(T0), T0, flying())
    assert sup.offer(line(), T0, flying())
    assert sup.step(T0, flying()).action == "track"
    decisions(sup)
    # An obstacle behind the vehicle (in the part already flown) does not stop the plan.
    half = T0 + S // 2
    there = flying(position=(0.5, 0.0, 1.5), velocity=(1.0, 0.0, 0.0))
    sup.offer_map(esdf_map(half, [(wall_x(0.2), -0.1)]), half, there)
    assert sup.step(half, there).action == "track" and decisions(sup) == []
    # One that appears ahead does: brake, then hold at the stopping point (clear of the wall).
    sup.offer_map(esdf_map(half, [(wall_x(1.6), -0.1)]), half, there)
    (decision, reason), *_ = decisions(sup)
    assert decision == "brake" and reason.startswith("new map: the plan being flown enters")
    assert "between waypoints 15 and 16" in reason
    held = sup.step(half, there)
    assert held.action == "hold" and np.allclose(held.hold_position, (0.7, 0.0, 1.5))
    assert sup.counters["plans_stopped_occupied"] == 1


def test_the_hold_does_not_aim_past_an_occupied_voxel():
    sup = Supervisor()
    sup.offer_map(esdf_map(T0, [(wall_x(0.5), -0.1)]), T0, flying())
    moving = flying(velocity=(2.0, 0.0, 0.0))  # stops 0.8 m ahead at 2.5 m/s^2: past the wall
    held = sup.step(T0, moving)
    assert held.action == "hold" and np.allclose(held.hold_position, (0.0, 0.0, 1.5))
    assert "the stopping point is past an occupied voxel: holding here" in held.status
    free = Supervisor()
    free.offer_map(esdf_map(T0), T0, flying())
    assert np.allclose(free.step(T0, moving).hold_position, (0.8, 0.0, 1.5))


def test_require_map_refuses_without_a_map_and_brakes_when_it_goes_stale():
    sup = Supervisor(SupervisorConfig(require_map=True))
    assert not sup.offer(line(), T0, flying())
    assert "occupancy check off: no map and require_map is set" in decisions(sup)[0][1]
    sup.offer_map(esdf_map(T0), T0, flying())
    assert sup.offer(line(stamp_ns=T0 + S // 10), T0 + S // 10, flying())
    assert sup.step(T0 + S // 10, flying()).action == "track"
    decisions(sup)
    # The map stops coming: 2 s later the plan must not fly on.
    sup.offer(line(stamp_ns=T0 + 2 * S), T0 + 2 * S, flying())
    assert sup.step(T0 + 2 * S + S // 10, flying()).action == "hold"
    assert ("brake", "occupancy check off: map older than 2.0 s and require_map is set") in (
        decisions(sup)
    )


def test_occupancy_config_rejects_bad_values():
    with pytest.raises(ValueError, match="occupancy_clearance_m"):
        SupervisorConfig(occupancy_clearance_m=-0.1)
    with pytest.raises(ValueError, match="max_map_age_s"):
        SupervisorConfig(max_map_age_s=0.0)
    with pytest.raises(ValueError, match="escape_radius_m"):
        SupervisorConfig(escape_radius_m=float("nan"))


# -- looking towards what blocks the plans (rule 9) --------------------------------------------


def test_a_vehicle_held_by_refused_plans_turns_to_look_where_they_were_blocked():
    # A wall at y >= 1 (north); the plans go north through it; the vehicle faces wherever.
    sup = Supervisor(SupervisorConfig(look_sweep_deg=30.0, look_period_s=4.0))
    wall_north = (slice(None), slice(cell(1.0, axis=1), None), slice(None))
    sup.offer_map(esdf_map(T0, [(wall_north, -0.1)]), T0, flying())
    north = Plan.from_arrays(T0, 0.1, np.arange(21)[:, None] * [0.0, 0.1, 0.0] + [0, 0, 1.5], None)
    assert not sup.offer(north, T0, flying())
    first = sup.step(T0, flying())
    assert first.action == "hold" and first.hold_yaw == pytest.approx(np.pi / 2)  # at the wall
    assert np.allclose(first.hold_position, (0.0, 0.0, 1.5))  # turning in place, not moving
    # A quarter period on, the sweep is at its widest; while refusals keep coming it goes on.
    later = T0 + S
    assert not sup.offer(Plan.from_arrays(later, 0.1, north.waypoints, None), later, flying())
    swept = sup.step(later, flying())
    assert swept.hold_yaw == pytest.approx(np.pi / 2 + np.radians(30.0))
    assert np.allclose(swept.hold_position, first.hold_position)
    assert sup.counters["looks_when_blocked"] == 1 and sup.counters["hold_cycles_looking"] == 2
    # Refusals stop coming (no planner): the heading is kept.
    assert sup.step(later + 2 * S, flying()).hold_yaw is None
    # A plan that passes ends the look.
    sup.offer_map(esdf_map(later, []), later, flying())
    east = line(stamp_ns=later + 2 * S)
    assert sup.offer(east, later + 2 * S, flying())
    assert sup.step(later + 2 * S, flying()).action == "track"


def test_plans_refused_by_the_limits_or_the_geofence_turn_the_vehicle_where_they_head():
    # As in mirror_corridor: held facing a wall, the route's sub-goal behind the camera, every
    # plan refused by the geofence; without this the heading never changes.
    sup = Supervisor(SupervisorConfig(look_sweep_deg=0.0, geofence_min=(-20.0, -0.3, 0.0)))
    south_east = np.arange(21)[:, None] * [0.1, -0.1, 0.0] + [0.0, 0.0, 1.5]
    assert not sup.offer(Plan.from_arrays(T0, 0.1, south_east, None), T0, flying())
    held = sup.step(T0, flying())
    assert held.action == "hold" and held.hold_yaw == pytest.approx(-np.pi / 4)
    assert np.allclose(held.hold_position, (0.0, 0.0, 1.5))
    sup = Supervisor(SupervisorConfig(look_sweep_deg=0.0))
    assert not sup.offer(line(speed=9.0), T0, flying())  # too fast (rule 1): east
    assert sup.step(T0, flying()).hold_yaw == pytest.approx(0.0)
    nan = line().waypoints.copy()
    nan[:] = np.nan
    fresh = Supervisor()
    assert not fresh.offer(Plan.from_arrays(T0, 0.1, nan, None), T0, flying())
    assert fresh.step(T0, flying()).hold_yaw is None  # nowhere to look


def test_holds_for_other_reasons_and_looking_turned_off_keep_the_heading():
    sup = Supervisor()
    assert sup.step(T0, flying()).hold_yaw is None  # no plan at all
    off = Supervisor(SupervisorConfig(look_when_blocked=False))
    assert not off.offer(line(speed=9.0), T0, flying())
    assert off.step(T0, flying()).hold_yaw is None
    off.offer_map(esdf_map(T0, [(wall_x(1.0), -0.1)]), T0, flying())
    assert not off.offer(line(), T0, flying())
    assert off.step(T0, flying()).hold_yaw is None
    with pytest.raises(ValueError, match="look_period_s"):
        SupervisorConfig(look_period_s=0.0)


def test_the_limits_default_to_the_contracts_vehicle_limits():
    from trustnav_schemas.vehicle import MAX_ACCEL_MPS2, MAX_SPEED_MPS

    config = SupervisorConfig()
    assert (config.max_speed_mps, config.max_accel_mps2) == (MAX_SPEED_MPS, MAX_ACCEL_MPS2)
