"""Every supervisor rule on the pure core: accept, stale -> brake, reject with reasons, link, idle."""

import numpy as np
import pytest

from trustnav_gateway.setpoints import Plan
from trustnav_gateway.supervisor import Supervisor, SupervisorConfig, VehicleSnapshot, check_plan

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
