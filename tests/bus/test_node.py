"""The bus between real OS processes over a real zenoh router: pub/sub, query, liveliness, garbage."""

import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from testutil import wait_until

from trustnav_bus import Node, RequestError
from trustnav_schemas import keys
from trustnav_schemas.messages import Goal, PlanRequest, RgbdFrame, ServiceStatus, Trajectory

PEER = Path(__file__).with_name("peer.py")


def start_peer(role: str, endpoint: str, *args: str) -> subprocess.Popen:
    process = subprocess.Popen(
        [sys.executable, str(PEER), role, endpoint, *args], stdout=subprocess.PIPE, text=True
    )
    assert process.stdout.readline().strip() == "ready"
    return process


def test_two_process_pub_sub(router_endpoint, bus_settings):
    received: list[Goal] = []
    with Node("listener", bus_settings("listener"), handle_signals=False) as node:
        node.subscribe(keys.PLANNER_GOAL.at("uav1"), received.append)
        peer = start_peer("publish-goals", router_endpoint, "20")
        peer.wait(timeout=30)
        assert wait_until(lambda: len(received) == 20)
    assert [g.goal_id for g in received] == list(range(20))
    assert received[3].position == (3.0, 0.0, 1.0)


def test_queryable_across_processes(router_endpoint, bus_settings):
    peer = start_peer("serve-plans", router_endpoint)
    try:
        with Node("asker", bus_settings("asker"), handle_signals=False) as node:
            request = PlanRequest.example()
            reply = None
            for _ in range(20):  # the queryable's route may take a moment to reach us
                try:
                    reply = node.request(keys.PLANNER_PLAN.at("uav1"), request, timeout=1.0)
                    break
                except RequestError:
                    time.sleep(0.1)
            assert isinstance(reply, Trajectory)
            assert reply.goal_id == request.goal.goal_id
            assert np.allclose(reply.waypoints[-1], request.goal.position)
    finally:
        peer.terminate()
        peer.wait(timeout=10)


def test_request_without_queryable_times_out_clearly(bus_settings):
    with (
        Node("asker", bus_settings("asker"), handle_signals=False) as node,
        pytest.raises(RequestError, match="no queryable answered"),
    ):
        node.request(keys.PLANNER_PLAN.at("uav9"), PlanRequest.example(), timeout=0.5)


def test_liveliness_appears_and_vanishes_when_killed(router_endpoint, bus_settings):
    token = keys.health_token("uav1", "peer", "peer-hold")

    with Node("watcher", bus_settings("watcher"), handle_signals=False) as node:

        def alive() -> bool:
            replies = node.session.liveliness().get(token, timeout=0.5)
            return any(r.ok is not None for r in replies)

        assert not alive()
        peer = start_peer("hold", router_endpoint)
        assert wait_until(alive)
        peer.kill()  # no clean shutdown: the router must notice the lost session
        peer.wait()
        assert wait_until(lambda: not alive(), timeout=20)


def test_garbage_flood_leaves_subscriber_alive_and_counted(router_endpoint, bus_settings):
    """Acceptance: 10,000 garbage payloads, the subscriber survives, its status counts them,
    and a valid message sent afterwards arrives."""
    received: list[Goal] = []
    statuses: list[ServiceStatus] = []
    with (
        Node("victim", bus_settings("victim", status_period_s=0.5), handle_signals=False) as victim,
        Node("observer", bus_settings("observer"), handle_signals=False) as observer,
    ):
        victim.subscribe(keys.PLANNER_GOAL.at("uav1"), received.append, queue_size=20000)
        observer.subscribe(keys.status_key("uav1", "victim", "victim"), statuses.append)
        peer = start_peer("flood-garbage", router_endpoint, "10000")
        peer.wait(timeout=60)
        assert wait_until(lambda: any(g.goal_id == 4242 for g in received), timeout=20)
        key = keys.PLANNER_GOAL.at("uav1").expr

        def counted() -> int:
            return max(
                (s.streams[key].decode_errors for s in statuses if key in s.streams), default=0
            )

        assert wait_until(lambda: counted() >= 9000, timeout=10), counted()
    assert statuses[-1].last_error is not None


def test_latest_only_gives_newest_and_counts_dropped(bus_settings):
    with (
        Node("cam", bus_settings("cam"), handle_signals=False) as cam,
        Node("slow", bus_settings("slow"), handle_signals=False) as slow,
    ):
        key = keys.CAMERA_RGBD.at("uav1")
        latest = slow.subscribe_latest(key)
        publisher = cam.publisher(key)
        time.sleep(0.5)
        base = RgbdFrame.example()
        for i in range(30):
            publisher.put(base.model_copy(update={"frame_id": i, "stamp_ns": base.stamp_ns + i}))
            time.sleep(0.002)
        time.sleep(0.5)
        newest = latest.get(timeout=2.0)
        assert newest is not None and newest.frame_id == 29
        assert latest.get(timeout=0.2) is None
        assert slow.status().streams[key.expr].dropped >= 20


def test_latest_drops_out_of_order_stamps(bus_settings):
    with (
        Node("cam", bus_settings("cam"), handle_signals=False) as cam,
        Node("user", bus_settings("user"), handle_signals=False) as user,
    ):
        key = keys.CAMERA_RGBD.at("uav1")
        latest = user.subscribe_latest(key)
        publisher = cam.publisher(key)
        time.sleep(0.5)
        base = RgbdFrame.example()
        publisher.put(
            base.model_copy(update={"frame_id": 1, "stamp_ns": base.stamp_ns + 1_000_000})
        )
        assert latest.get(timeout=2.0).frame_id == 1
        publisher.put(base.model_copy(update={"frame_id": 2, "stamp_ns": base.stamp_ns}))
        assert latest.get(timeout=0.5) is None
        assert user.status().streams[key.expr].out_of_order == 1


def test_handler_exception_does_not_kill_subscription(bus_settings):
    seen = []

    def handler(goal: Goal) -> None:
        seen.append(goal.goal_id)
        if goal.goal_id == 0:
            raise RuntimeError("boom")

    with (
        Node("a", bus_settings("a"), handle_signals=False) as a,
        Node("b", bus_settings("b"), handle_signals=False) as b,
    ):
        b.subscribe(keys.PLANNER_GOAL.at("uav1"), handler)
        publisher = a.publisher(keys.PLANNER_GOAL.at("uav1"))
        time.sleep(0.5)
        for i in range(2):
            publisher.put(Goal(stamp_ns=time.time_ns(), goal_id=i, position=(0.0, 0.0, 1.0)))
        assert wait_until(lambda: seen == [0, 1])
        assert "boom" in b.status().last_error


def test_publisher_refuses_the_wrong_type(bus_settings):
    with Node("a", bus_settings("a"), handle_signals=False) as node:
        publisher = node.publisher(keys.PLANNER_GOAL.at("uav1"))
        with pytest.raises(TypeError, match="carries Goal"):
            publisher.put(Trajectory.example())


def test_stop_from_another_thread_ends_running(bus_settings):
    with Node("a", bus_settings("a"), handle_signals=False) as node:
        threading.Timer(0.2, node.stop).start()
        assert node.wait(5.0) and not node.running
