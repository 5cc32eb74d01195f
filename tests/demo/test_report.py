"""The demo's summary figures come from the states and plans seen, against the true scene."""

import numpy as np
import pytest

from trustnav.demo.report import FlightLog, path_length, plot, summarise
from trustnav.demo.world import demo_scene
from trustnav_schemas.geometry import Pose
from trustnav_schemas.messages import ServiceStatus, Trajectory, VehicleState
from trustnav_sim.truth import TrueDistanceField


def _state(t_s: float, position) -> VehicleState:
    base = VehicleState.example()
    return base.model_copy(
        update={"stamp_ns": int(t_s * 1e9), "pose": Pose(position=tuple(position))}
    )


def _log(points, goal_sent_s=1.0, reached_s=None) -> FlightLog:
    log = FlightLog("uav1")
    log.states = [_state(i * 0.5, p) for i, p in enumerate(points)]
    log.goal_sent_ns = int(goal_sent_s * 1e9)
    log.reached_ns = None if reached_s is None else int(reached_s * 1e9)
    return log


def test_path_length():
    assert path_length(np.array([[0, 0, 0], [3, 4, 0], [3, 4, 1]], float)) == pytest.approx(6.0)


def test_summary_measures_clearance_against_true_geometry():
    scene = demo_scene(0)
    truth = TrueDistanceField(scene)
    y, z = scene.start[1], 1.5
    # Straight through the glass partition: contact, whatever the depth camera said.
    points = [(x, y, z) for x in np.linspace(2.0, 9.0, 15)]
    log = _log(points, goal_sent_s=0.0, reached_s=7.0)
    log.plans = [
        Trajectory.example().model_copy(update={"stamp_ns": int(t * 1e9)}) for t in (1, 2, 3)
    ]
    summary = summarise(log, truth.distance, scene.goal, 0.4, duration_s=30.0)
    assert summary["contact"] and summary["min_clearance_m"] < 0.2
    assert summary["reached"]
    assert summary["path_length_m"] == pytest.approx(7.0, abs=0.6)
    assert summary["replan_hz"] == pytest.approx(3 / 7.0, rel=0.05)


def test_summary_of_a_clear_path_has_no_contact():
    scene = demo_scene(0)
    truth = TrueDistanceField(scene)
    points = [(x, 2.0, 1.5) for x in np.linspace(2.0, 4.0, 5)]
    summary = summarise(
        _log(points, goal_sent_s=0.0), truth.distance, scene.goal, 0.4, duration_s=10.0
    )
    assert not summary["contact"] and summary["min_clearance_m"] > 0.5
    assert not summary["reached"]


def test_service_latencies_are_reported():
    log = _log([(2.0, 2.0, 1.5)] * 3, goal_sent_s=0.0)
    status = ServiceStatus.example().model_copy(update={"service": "planner", "instance": "p1"})
    log.statuses[("planner", "p1")] = status
    summary = summarise(log, lambda p: np.ones(len(p)), (0, 0, 0), 0.4, duration_s=3.0)
    assert summary["services"]["planner"]["latency_ms"]["update"] == {"p50": 5.0, "p95": 7.0}


def test_report_plot_is_written(tmp_path):
    scene = demo_scene(0)
    log = _log([(x, 4.0, 1.5) for x in np.linspace(2, 12, 20)], goal_sent_s=0.0)
    summary = summarise(log, TrueDistanceField(scene).distance, scene.goal, 0.4, duration_s=20.0)
    plot(tmp_path / "report.png", scene, [log], [summary], TrueDistanceField(scene).distance)
    assert (tmp_path / "report.png").stat().st_size > 10_000
    plot(tmp_path / "no_truth.png", scene, [log], [summary])
    assert (tmp_path / "no_truth.png").stat().st_size > 10_000
