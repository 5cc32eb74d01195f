"""The test patterns' reference: trapezoidal legs that stop at corners, and the run-out leg."""

import math

import numpy as np
import pytest

from trustnav_gateway.pattern import Segment, build_pattern, horizon_trajectory, probe_trajectories


def test_segment_trapezoid_reaches_the_end_at_rest():
    leg = Segment(np.zeros(3), np.array([2.0, 0.0, 0.0]), speed_mps=1.0, accel_mps2=1.5)
    assert leg.duration_s == pytest.approx(2.0 / 1.0 + 1.0 / 1.5)  # cruise + one ramp's worth
    mid_p, mid_v = leg.at(leg.duration_s / 2)
    assert mid_p[0] == pytest.approx(1.0) and mid_v[0] == pytest.approx(1.0)
    end_p, end_v = leg.at(leg.duration_s + 5.0)
    assert np.allclose(end_p, (2.0, 0.0, 0.0)) and np.allclose(end_v, 0.0)
    short = Segment(np.zeros(3), np.array([0.1, 0.0, 0.0]), speed_mps=1.0, accel_mps2=1.5)
    assert np.linalg.norm(short.at(short.duration_s / 2)[1]) < 1.0  # a triangle, never at speed


def test_square_visits_its_corners_and_stops_publishing_at_speed():
    origin = np.array([1.0, 1.0, 1.5])
    pattern, stop_at = build_pattern("square", origin, math.pi / 2, 2.0, 1.0)  # facing north
    corners = [pattern.at(float(t))[0] for t in pattern.starts[:-1]]
    expected = [origin + d for d in ([0, 0, 0], [0, 2, 0], [-2, 2, 0], [-2, 0, 0], [0, 0, 0])]
    assert np.allclose(corners, expected, atol=1e-9)
    assert np.linalg.norm(pattern.at(stop_at)[1]) == pytest.approx(1.0)
    trajectory = horizon_trajectory(pattern, 0.0, 123, goal_id=1)
    assert trajectory.waypoints.shape == (21, 3) and trajectory.dt_s == 0.1
    with pytest.raises(ValueError, match="unknown pattern"):
        build_pattern("circle", origin, 0.0, 1.0, 1.0)


def test_probes_are_unflyable():
    probes = probe_trajectories(np.array([0.0, 0.0, 1.5]), 0.0, 5)
    assert np.abs(probes["geofence"].waypoints).max() >= 1000.0
    assert np.isnan(probes["nan"].waypoints).any()
