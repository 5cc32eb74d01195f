"""Trajectory sampling and setpoint encoding, against closed-form trajectories and hand conversions."""

import itertools
import math

import numpy as np
import pytest

from trustnav_gateway import setpoints
from trustnav_gateway.setpoints import Plan, sample

T0 = 1_000_000_000_000


def test_constant_velocity_line_is_sampled_exactly():
    t = np.arange(11) * 0.1
    plan = Plan.from_arrays(T0, 0.1, np.stack([t, 0 * t, 1.5 + 0 * t], 1), None)
    now = sample(plan, T0 + 350_000_000)
    assert np.allclose(now.position, (0.35, 0.0, 1.5))
    assert np.allclose(now.velocity, (1.0, 0.0, 0.0))
    assert np.allclose(now.acceleration, 0.0, atol=1e-9)
    assert now.yaw == pytest.approx(0.0) and not now.finished


def test_constant_acceleration_is_exact_with_given_velocities():
    # p = a t^2 / 2 is a polynomial of degree 2: the cubic Hermite reproduces it exactly.
    a = np.array([0.4, -0.2, 0.1])
    t = np.arange(21)[:, None] * 0.1
    plan = Plan.from_arrays(T0, 0.1, 0.5 * a * t**2, a * t)
    for time_s in (0.05, 0.73, 1.99):
        now = sample(plan, T0 + int(time_s * 1e9))
        assert np.allclose(now.position, 0.5 * a * time_s**2, atol=1e-12)
        assert np.allclose(now.velocity, a * time_s, atol=1e-12)
        assert np.allclose(now.acceleration, a, atol=1e-9)


def test_before_start_is_clamped_and_past_end_is_the_last_point_at_rest():
    waypoints = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 1.0], [0.0, 2.0, 1.0]])
    plan = Plan.from_arrays(T0, 0.5, waypoints, None)
    assert np.allclose(sample(plan, T0 - 100_000_000).position, waypoints[0])
    end = sample(plan, T0 + 2_000_000_000)
    assert end.finished and np.allclose(end.position, waypoints[-1])
    assert np.allclose(end.velocity, 0.0) and end.yaw is None
    # Moving north in ENU: yaw pi/2.
    assert sample(plan, T0 + 300_000_000).yaw == pytest.approx(math.pi / 2)


def test_tracking_setpoint_is_converted_to_ned_with_yaw_along_the_path():
    now = setpoints.Sample(
        position=np.array([1.0, 2.0, 3.0]),
        velocity=np.array([0.0, 1.0, 0.5]),
        acceleration=np.array([0.1, 0.0, -0.2]),
        yaw=math.pi / 2,
        finished=False,
    )
    message = setpoints.tracking_setpoint(now, 1234, 1, 1, yaw_along_path=True, last_yaw_enu=None)
    assert message.coordinate_frame == 1  # MAV_FRAME_LOCAL_NED
    assert message.type_mask == 0x0800
    assert (message.x, message.y, message.z) == pytest.approx((2.0, 1.0, -3.0))
    assert (message.vx, message.vy, message.vz) == pytest.approx((1.0, 0.0, -0.5))
    assert (message.afx, message.afy, message.afz) == pytest.approx((0.0, 0.1, 0.2))
    assert message.yaw == pytest.approx(0.0)  # north is NED yaw 0
    fixed = setpoints.tracking_setpoint(now, 1234, 1, 1, yaw_along_path=False, last_yaw_enu=None)
    assert fixed.type_mask == 0x0C00
    # Too slow for a path direction and no previous yaw: the autopilot keeps its heading.
    slow = setpoints.Sample(now.position, np.zeros(3), np.zeros(3), None, False)
    assert setpoints.tracking_setpoint(slow, 0, 1, 1, True, None).type_mask == 0x0C00
    held = setpoints.tracking_setpoint(slow, 0, 1, 1, True, 0.0)
    assert held.type_mask == 0x0800 and held.yaw == pytest.approx(math.pi / 2)


def test_hold_setpoint_and_stopping_point():
    message = setpoints.hold_setpoint(np.array([1.0, -2.0, 1.5]), 10, 1, 1)
    assert message.type_mask == 0x0DF8
    assert (message.x, message.y, message.z) == pytest.approx((-2.0, 1.0, -1.5))
    stop = setpoints.stopping_point(np.array([0.0, 0.0, 1.0]), np.array([2.0, 0.0, 0.0]), 4.0)
    assert np.allclose(stop, (0.5, 0.0, 1.0))  # v^2 / (2 a) = 4 / 8


def test_flown_path_is_the_sampled_curve_from_now_at_most_the_spacing_apart():
    # A tight curve with given velocities: the Hermite path bulges away from the waypoints' chords.
    angle = np.linspace(0.0, 1.5 * math.pi, 13)
    waypoints = np.stack([np.cos(angle), np.sin(angle), 1.0 + 0 * angle], 1)
    velocities = np.stack([-np.sin(angle), np.cos(angle), 0 * angle], 1) * 2.0
    plan = Plan.from_arrays(T0, 0.2, waypoints, velocities)
    now = T0 + 730_000_000  # 3.65 waypoints in
    path, u = setpoints.flown_path(plan, now, 0.05)
    assert u[0] == pytest.approx(3.65) and u[-1] == 12 and np.all(np.diff(u) > 0)
    assert np.allclose(path[0], sample(plan, now).position)
    assert np.allclose(path[-1], waypoints[-1])
    for k in (1, len(u) // 2, len(u) - 2):
        expected = sample(plan, T0 + round(u[k] * 0.2 * 1e9)).position
        assert np.allclose(path[k], expected, atol=1e-6)
    assert set(range(4, 13)) <= set(u.tolist())  # every waypoint still ahead is on the path
    # Along the curve (checked on a 20x finer sampling of each piece), no piece exceeds 0.05 m.
    fine_u = np.concatenate(
        [np.linspace(a, b, 21)[:-1] for a, b in itertools.pairwise(u)] + [u[-1:]]
    )
    fine = np.array([sample(plan, T0 + round(x * 0.2 * 1e9)).position for x in fine_u])
    arcs = np.add.reduceat(
        np.linalg.norm(np.diff(fine, axis=0), axis=1), np.arange(0, 20 * (len(u) - 1), 20)
    )
    assert arcs.max() <= 0.05


def test_flown_path_before_the_stamp_and_past_the_end():
    waypoints = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 1.0], [0.0, 2.0, 1.0]])
    plan = Plan.from_arrays(T0, 0.5, waypoints, None)
    path, u = setpoints.flown_path(plan, T0 - 1_000_000_000, 0.1)
    assert u[0] == 0 and np.allclose(path[0], waypoints[0]) and np.allclose(path[-1], waypoints[-1])
    path, u = setpoints.flown_path(plan, T0 + 5_000_000_000, 0.1)
    assert u.tolist() == [2.0] and np.allclose(path, waypoints[-1:])


def test_flown_path_follows_a_loop_that_the_waypoints_do_not_show():
    # Two waypoints 0.1 m apart, velocities out and back: the flown curve bulges 0.15 m sideways.
    plan = Plan.from_arrays(
        T0, 0.2, np.array([[0.0, 0.0, 1.0], [0.1, 0.0, 1.0]]), np.array([[0, 3.0, 0], [0, -3.0, 0]])
    )
    path, _ = setpoints.flown_path(plan, T0, 0.05)
    middle = sample(plan, T0 + 100_000_000).position
    assert middle[1] == pytest.approx(0.15)
    assert path[:, 1].max() == pytest.approx(0.15, abs=0.005)
    steps = np.linalg.norm(np.diff(path, axis=0), axis=1)
    assert steps.max() <= 0.05 and len(path) >= 8


def test_a_hold_that_looks_sends_the_heading_too():
    message = setpoints.hold_setpoint(np.array([1.0, -2.0, 1.5]), 10, 1, 1, yaw_enu=np.pi / 2)
    assert message.type_mask == 0x09F8  # position and yaw; velocity, acceleration, rate ignored
    assert message.yaw == pytest.approx(0.0)  # ENU north is NED heading 0
    assert (message.x, message.y, message.z) == pytest.approx((-2.0, 1.0, -1.5))
