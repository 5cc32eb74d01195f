"""The planner service as real processes on a real zenoh router: trajectories on a new goal and at
the replan rate, one-shot plans, degraded inputs reported, and two instances side by side."""

import json
import os
import subprocess
import sys
import time

import pytest
from testutil import wait_until

from trustnav_bus import Node
from trustnav_planner.checkpoint import save_checkpoint
from trustnav_schemas import keys
from trustnav_schemas.messages import PlanRequest, Trajectory

from .helpers import esdf, goal, reliability, state, tiny_checkpoint

NS = "uav1"


def _start(tmp_path, router_endpoint, instance: str) -> subprocess.Popen:
    ckpt = tmp_path / "ckpt"
    if not ckpt.exists():
        c = tiny_checkpoint()
        save_checkpoint(ckpt, c.model, c.normalizer, c.schedule, {"model_id": "tiny-test"})
    config = tmp_path / f"{instance}.json"
    config.write_text(
        json.dumps(
            {
                "checkpoint": str(ckpt),
                "replan_hz": 4.0,
                "planner": {
                    "sampler": {"num_candidates": 4, "steps": 3, "fast_steps": 2},
                    "stale_state_s": 30.0,
                    "stale_esdf_s": 30.0,
                    "stale_reliability_s": 30.0,
                },
                "bus": {
                    "connect": [router_endpoint],
                    "namespaces": [NS],
                    "instance": instance,
                    "status_period_s": 0.2,
                },
            }
        )
    )
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.Popen(
        [sys.executable, "-m", "trustnav_planner.cli", "service", "--config", str(config)], env=env
    )


@pytest.fixture
def planners(router_endpoint, tmp_path):
    processes = [_start(tmp_path, router_endpoint, name) for name in ("planner-a", "planner-b")]
    yield processes
    for process in processes:
        process.terminate()
    for process in processes:
        try:
            process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            process.kill()


def test_service_plans_reports_and_elects_one_publisher(planners, bus_settings) -> None:
    trajectories: list[Trajectory] = []
    statuses = {"planner-a": [], "planner-b": []}
    with Node("tester", bus_settings("tester", namespaces=[NS]), handle_signals=False) as node:
        node.subscribe(keys.PLANNER_TRAJECTORY.at(NS), trajectories.append)
        for name, box in statuses.items():
            node.subscribe(keys.status_key(NS, "planner", name), box.append)
        assert wait_until(lambda: all(statuses.values()), timeout=90), "the services never came up"
        time.sleep(0.5)  # let the services' subscriptions reach the router
        pub_state = node.publisher(keys.VEHICLE_STATE.at(NS))
        pub_goal = node.publisher(keys.PLANNER_GOAL.at(NS))
        pub_esdf = node.publisher(keys.MAPPING_ESDF.at(NS))
        pub_rel = node.publisher(keys.RELIABILITY_MAP.at(NS))
        now = time.time_ns()
        pub_state.put(state(stamp=now))
        pub_goal.put(goal(goal_id=3, stamp=now))
        # No ESDF or reliability map yet: plans come, flagged degraded with the reason.
        assert wait_until(lambda: trajectories, timeout=30)
        first = trajectories[-1]
        assert first.goal_id == 3 and first.degraded
        assert any("no ESDF" in w for w in first.warnings)
        assert any("no reliability map" in w for w in first.warnings)
        pub_esdf.put(esdf(stamp=now))
        pub_rel.put(reliability(stamp=now))
        assert wait_until(
            lambda: "esdf" in trajectories[-1].inputs and "reliability" in trajectories[-1].inputs,
            timeout=30,
        )
        latest = trajectories[-1]
        assert latest.inputs["esdf"] == now and latest.candidates.shape[0] == 4
        # Replans at the configured rate, from one elected instance only.
        n = len(trajectories)
        assert wait_until(lambda: len(trajectories) >= n + 3, timeout=30)
        assert len({t.planner for t in trajectories}) == 1
        # One-shot plan through the queryable (any instance may answer).
        reply = node.request(
            keys.PLANNER_PLAN.at(NS),
            PlanRequest(stamp_ns=now, state=state(stamp=now), goal=goal(goal_id=9, stamp=now)),
            timeout=30,
        )
        assert isinstance(reply, Trajectory) and reply.goal_id == 9
        # Status: plan latency, counters and each instance's role.
        assert wait_until(
            lambda: all(
                s[-1].counters.get("plans", 0) >= 1
                for s in statuses.values()
                if s[-1].notes.get(f"{NS}.role") == "active"
            ),
            timeout=10,
        )
        roles = sorted(s[-1].notes.get(f"{NS}.role", "") for s in statuses.values())
        assert roles[0] == "active" and roles[1].startswith("standby")
        active = next(s[-1] for s in statuses.values() if s[-1].notes.get(f"{NS}.role") == "active")
        assert active.latencies_ms["plan_ms"].n >= 3 and active.notes["model"] == "tiny-test"
    assert all(p.poll() is None for p in planners)
