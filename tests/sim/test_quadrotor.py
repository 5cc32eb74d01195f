"""The quadrotor model: hover, step response, limits, line tracking, floor contact, determinism."""

import math

import numpy as np
import pytest

from trustnav_sim.quadrotor import (
    GRAVITY,
    Quadrotor,
    QuadrotorParams,
    QuadrotorState,
    TrackingTarget,
    limit_thrust,
    matrix_to_quaternion,
    quaternion_to_matrix,
    roll_pitch_yaw_to_quaternion,
)


def _fly(
    quad: Quadrotor, target: TrackingTarget, seconds: float, dt: float = 0.05
) -> list[QuadrotorState]:
    return [quad.step(dt, target) for _ in range(round(seconds / dt))]


def test_hover_holds_position_and_attitude():
    start = np.array([1.0, -2.0, 1.5])
    quad = Quadrotor(state=QuadrotorState(position=start))
    states = _fly(quad, TrackingTarget(position=start, yaw=0.0), 5.0)
    drift = max(float(np.linalg.norm(s.position - start)) for s in states)
    assert drift < 0.01
    assert states[-1].tilt_rad < 1e-3
    assert not states[-1].on_ground


def test_position_step_settles_without_large_overshoot():
    quad = Quadrotor(state=QuadrotorState(position=[0.0, 0.0, 1.0]))
    goal = np.array([3.0, 0.0, 1.0])
    states = _fly(quad, TrackingTarget(position=goal), 6.0)
    x = np.array([s.position[0] for s in states])
    assert x.max() < 3.0 + 0.15  # overshoot < 5 %
    assert abs(x[-1] - 3.0) < 0.02
    settled = np.flatnonzero(np.abs(x - 3.0) > 0.05)
    assert settled.size and (settled[-1] + 1) * 0.05 < 4.0  # within 5 cm in under 4 s


def test_tilt_and_thrust_limits_respected_under_aggressive_commands():
    params = QuadrotorParams()
    quad = Quadrotor(params, QuadrotorState(position=[0.0, 0.0, 2.0]))
    states = _fly(quad, TrackingTarget(position=[50.0, -30.0, 8.0]), 4.0, dt=0.01)
    tilts = [s.tilt_rad for s in states]
    assert max(tilts) <= params.max_tilt_rad + 1e-6
    assert max(tilts) > params.max_tilt_rad - math.radians(1.0)  # the limit is actually reached
    speeds = [float(np.linalg.norm(s.velocity[:2])) for s in states]
    assert max(speeds) <= params.max_speed_mps * 1.05
    thrust = limit_thrust(np.array([100.0, 0.0, 100.0]), params)
    assert np.linalg.norm(thrust) <= params.max_thrust_n + 1e-9
    assert math.atan2(np.linalg.norm(thrust[:2]), thrust[2]) <= params.max_tilt_rad + 1e-9


def test_tracks_one_metre_per_second_line():
    direction = np.array([1.0, 1.0, 0.2]) / np.linalg.norm([1.0, 1.0, 0.2])
    quad = Quadrotor(state=QuadrotorState(position=[0.0, 0.0, 1.0], velocity=direction))
    errors = []
    dt = 0.02
    for k in range(1, 300):
        t = k * dt
        ref = np.array([0.0, 0.0, 1.0]) + direction * t
        state = quad.step(dt, TrackingTarget(position=ref, velocity=direction, yaw=math.pi / 4))
        errors.append(np.linalg.norm(state.position - ref))
    assert float(np.sqrt(np.mean(np.square(errors)))) < 0.1
    assert abs(state.yaw - math.pi / 4) < 0.02


def test_velocity_only_target_ignores_position():
    quad = Quadrotor(state=QuadrotorState(position=[0.0, 0.0, 1.0]))
    states = _fly(quad, TrackingTarget(velocity=[0.0, 1.5, 0.0]), 4.0)
    assert np.allclose(states[-1].velocity, [0.0, 1.5, 0.0], atol=0.02)


def test_floor_contact_idle_and_takeoff():
    quad = Quadrotor(state=QuadrotorState(position=[0.0, 0.0, 0.5]))
    states = _fly(quad, None, 2.0)
    assert states[-1].on_ground and states[-1].position[2] == pytest.approx(0.0)
    assert min(s.position[2] for s in states) >= 0.0
    states = _fly(quad, TrackingTarget(position=[0.0, 0.0, 1.0]), 5.0)
    assert not states[-1].on_ground and states[-1].position[2] == pytest.approx(1.0, abs=0.02)
    states = _fly(quad, TrackingTarget(velocity=[0.0, 0.0, -0.5]), 4.0)
    assert states[-1].on_ground and min(s.position[2] for s in states) >= 0.0


def test_deterministic_and_substep_independent_of_call_pattern():
    def run(dt: float) -> np.ndarray:
        quad = Quadrotor(state=QuadrotorState(position=[0.0, 0.0, 1.0]))
        for _ in range(round(2.0 / dt)):
            quad.step(dt, TrackingTarget(position=[2.0, 1.0, 1.5], yaw=1.0))
        return quad.state.position

    assert np.array_equal(run(0.05), run(0.05))
    assert np.allclose(run(0.05), run(0.01), atol=1e-9)


def test_quaternion_helpers_round_trip():
    q = roll_pitch_yaw_to_quaternion(0.1, -0.2, 2.5)
    assert np.allclose(matrix_to_quaternion(quaternion_to_matrix(q)), q)
    state = QuadrotorState(orientation=q)
    assert np.allclose(state.roll_pitch_yaw, (0.1, -0.2, 2.5))


def test_bad_parameters_are_rejected_with_the_field_name():
    with pytest.raises(ValueError, match="thrust_to_weight"):
        QuadrotorParams(thrust_to_weight=0.9)
    with pytest.raises(ValueError, match="max_tilt_rad"):
        QuadrotorParams(max_tilt_rad=2.0)
    with pytest.raises(ValueError, match="position"):
        TrackingTarget(position=[1.0, float("nan"), 0.0])
    with pytest.raises(ValueError, match="dt"):
        Quadrotor().step(0.0, None)
    assert QuadrotorParams().max_thrust_n == pytest.approx(2.5 * 1.5 * GRAVITY)
