"""The per-flight metrics and aggregates on hand-made traces with known answers."""

import math

import numpy as np
import pytest

from trustnav_eval.flights.loop import FlightTrace, auto_timeout
from trustnav_eval.flights.metrics import aggregate, flight_metrics, wilson
from trustnav_eval.flights.report import ablation_table, paired_delta_ci


def test_wilson_interval_matches_known_values():
    low, high = wilson(0, 10)
    assert low == 0.0 and high == pytest.approx(0.2775, abs=1e-4)
    low, high = wilson(95, 100)
    assert (low, high) == (pytest.approx(0.8882, abs=1e-4), pytest.approx(0.9785, abs=1e-4))
    assert all(math.isnan(v) for v in wilson(0, 0))


def trace_of(points: np.ndarray, dt: float = 0.02, reached: bool = True) -> FlightTrace:
    t = np.arange(len(points)) * dt
    v = np.gradient(points, dt, axis=0)
    trace = FlightTrace(truth=[(ti, *p, *vi) for ti, p, vi in zip(t, points, v, strict=True)])
    trace.goal_t = 0.0
    trace.reached_t = float(t[-1]) if reached else None
    trace.end_t = float(t[-1])
    trace.plans = [(0.1, False, 0.25), (0.3, True, 0.35)]
    return trace


def free_space(points: np.ndarray) -> np.ndarray:
    return np.full(len(points), 5.0)


def test_a_straight_flight_at_the_requested_height():
    x = np.linspace(0.0, 10.0, 501)  # 10 m in 10 s
    points = np.stack([x, np.zeros_like(x), np.full_like(x, 1.7)], axis=1)
    m = flight_metrics(trace_of(points), (10.0, 0.0, 1.5), free_space, 1.5, 8.0, 10.0)
    assert m["reached"] and not m["contact"] and m["success"]
    assert m["path_length_m"] == pytest.approx(10.0, abs=1e-3)
    assert m["time_s"] == pytest.approx(10.0) and m["time_ratio"] == pytest.approx(1.25)
    assert m["altitude_error_m"] == pytest.approx(0.2, abs=1e-6)
    assert m["stall_s"] == 0.0 and not m["orbit"]
    assert m["degraded_share"] == 0.5 and m["c2t_p50_ms"] == pytest.approx(300.0)


def test_contact_stall_and_orbit_are_seen():
    hover = np.tile([0.0, 0.0, 1.5], (400, 1))  # 8 s standing still
    angle = np.linspace(0.0, 4 * np.pi, 800)  # two circles of 1.5 m radius round the goal
    circle = np.stack([5 + 1.5 * np.cos(angle), 1.5 * np.sin(angle), np.full_like(angle, 1.5)], 1)
    points = np.concatenate([hover, np.linspace(hover[-1], circle[0], 100), circle])

    def wall_near_start(p: np.ndarray) -> np.ndarray:
        return np.where(p[:, 0] < 0.5, 0.1, 3.0)

    m = flight_metrics(
        trace_of(points, reached=False), (5.0, 0.0, 1.5), wall_near_start, 1.5, 5.0, 5.0
    )
    assert m["contact"] and not m["success"] and m["min_clearance_m"] == pytest.approx(0.1)
    assert m["stall_s"] == pytest.approx(7.98, abs=0.05) and m["stalled"]
    assert m["orbit"] and m["near_goal_path_m"] > 6.0
    assert m["time_ratio"] is None


def test_aggregates_and_ablations_pair_the_same_flights():
    ours = [
        {
            "flight_id": f"f{i}",
            "method": "ours",
            "ablation": "",
            "family": "a",
            "success": True,
            "contact": False,
            "altitude_error_m": 0.1,
        }
        for i in range(10)
    ]
    off = [dict(r, ablation="rule", success=i >= 3, contact=i == 0) for i, r in enumerate(ours)]
    result = aggregate(ours)
    assert result["n_flights"] == 10 and result["success_rate"] == 1.0
    assert result["success_ci95"] == [pytest.approx(0.7225, abs=1e-4), 1.0]
    table = ablation_table(ours + off + [dict(ours[0], flight_id="only-ablated", ablation="rule")])
    assert table["rule"]["n_flights"] == 10  # the flight ours did not fly is left out
    assert table["rule"]["success_delta"] == pytest.approx(-0.3)
    assert table["rule"]["contact_delta"] == pytest.approx(0.1)
    assert table["rule"]["flights_changed"] == 3
    low, high = paired_delta_ci(off, ours, "success")
    assert low < -0.3 < high <= 0.0


def test_the_timeout_follows_the_expert():
    assert auto_timeout(5.0) == 30.0
    assert auto_timeout(12.0) == 48.0
