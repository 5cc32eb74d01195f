"""The bus between real OS processes over a real zenoh router: pub/sub, query, liveliness, garbage."""

import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from testutil import wait_until
from zenoh import shm

import trustnav_bus.node as node_module
from trustnav_bus import BusSettings, Node, RequestError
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


def _frames(n: int, width: int = 640, height: int = 480) -> list[RgbdFrame]:
    base = RgbdFrame.example(width=width, height=height)
    rng = np.random.default_rng(3)
    return [
        base.model_copy(
            update={
                "frame_id": i,
                "stamp_ns": base.stamp_ns + i,
                "depth": rng.uniform(0.3, 8.0, base.depth.shape).astype(np.float32),
            }
        )
        for i in range(n)
    ]


def _shm_samples(node: Node, key) -> list[bool]:
    """Whether each raw sample on ``key`` arrived as shared memory (a second, raw subscriber)."""
    seen: list[bool] = []
    subscriber = node.session.declare_subscriber(
        key.expr, lambda sample: seen.append(sample.payload.as_shm() is not None)
    )
    node._closables.append(subscriber)
    return seen


def test_shared_memory_buffers_are_released_while_frames_are_held(bus_settings):
    """A pool of 8 MiB holds 3 frames of 2.1 MB: 24 frames go through it only if the subscriber
    lets go of each buffer, both when its latest-only inbox replaces an unread sample and when
    the consumer keeps every decoded frame."""
    frames = _frames(24)
    key = keys.CAMERA_RGBD.at("uav1")
    with (
        Node("cam", bus_settings("cam", shm_pool_mib=8), handle_signals=False) as cam,
        Node("user", bus_settings("user"), handle_signals=False) as user,
    ):
        latest = user.subscribe_latest(key)
        via_shm = _shm_samples(user, key)
        publisher = cam.publisher(key)
        time.sleep(0.5)
        for frame in frames[:12]:  # nobody reads: the inbox keeps replacing its one sample
            publisher.put(frame)
            time.sleep(0.02)
        time.sleep(0.3)
        assert latest.get(timeout=2.0).frame_id == 11
        held = []
        for frame in frames[12:]:  # read and keep every frame
            publisher.put(frame)
            message = latest.get(timeout=2.0)
            assert message is not None and message.frame_id == frame.frame_id
            held.append(message)
        assert wait_until(lambda: len(via_shm) == 24)
        assert all(via_shm), via_shm
        assert cam.stats.counter("shm_fallback") == 0
        for message, frame in zip(held, frames[12:], strict=True):
            assert np.array_equal(message.depth, frame.depth)
            assert np.array_equal(message.rgb, frame.rgb)


def _put_one_frame(bus_settings, frame: RgbdFrame, **cam_fields) -> tuple[RgbdFrame | None, Node]:
    """Publish ``frame`` once from a node "cam" (bus settings ``cam_fields``) to a latest-only
    subscriber; returns what arrived and the (closed) publishing node, for its counters."""
    key = keys.CAMERA_RGBD.at("uav1")
    with (
        Node("cam", bus_settings("cam", **cam_fields), handle_signals=False) as cam,
        Node("user", bus_settings("user"), handle_signals=False) as user,
    ):
        latest = user.subscribe_latest(key)
        publisher = cam.publisher(key)
        time.sleep(0.5)
        publisher.put(frame)
        return latest.get(timeout=2.0), cam


def test_full_pool_falls_back_to_bytes(bus_settings):
    frame = _frames(1)[0]  # 2.1 MB, more than the 1 MiB pool
    message, cam = _put_one_frame(bus_settings, frame, shm_pool_mib=1)
    assert message is not None and np.array_equal(message.depth, frame.depth)
    assert cam.stats.counter("shm_fallback") == 1


def test_unavailable_shared_memory_falls_back_to_bytes(bus_settings, monkeypatch):
    class NoShm:
        @classmethod
        def default_backend(cls, size):
            raise OSError("no /dev/shm here")

    monkeypatch.setattr(shm, "ShmProvider", NoShm)
    frames = _frames(2, 320, 240)
    key = keys.CAMERA_RGBD.at("uav1")
    with (
        Node("cam", bus_settings("cam"), handle_signals=False) as cam,
        Node("user", bus_settings("user"), handle_signals=False) as user,
    ):
        received = []
        user.subscribe(key, received.append)
        publisher = cam.publisher(key)
        time.sleep(0.5)
        for frame in frames:
            publisher.put(frame)
        assert wait_until(lambda: len(received) == 2)
        assert cam.stats.counter("shm_unavailable") == 1  # tried once, then bytes
        assert np.array_equal(received[1].depth, frames[1].depth)


def test_shared_memory_off_sends_bytes_over_tcp(bus_settings):
    frames = _frames(3, 320, 240)
    key = keys.CAMERA_RGBD.at("uav1")
    with (
        Node("cam", bus_settings("cam", shared_memory=False), handle_signals=False) as cam,
        Node("user", bus_settings("user"), handle_signals=False) as user,
    ):
        assert cam.shm is None
        received = []
        user.subscribe(key, received.append)
        via_shm = _shm_samples(user, key)
        publisher = cam.publisher(key)
        time.sleep(0.5)
        for frame in frames:
            publisher.put(frame)
        assert wait_until(lambda: len(received) == 3 and len(via_shm) == 3)
        assert not any(via_shm)
        assert [m.frame_id for m in received] == [0, 1, 2]
        assert np.array_equal(received[2].depth, frames[2].depth)


def test_shared_memory_setting_reaches_the_zenoh_config():
    assert BusSettings().zenoh().get_json("transport/shared_memory/enabled") == "true"
    off = BusSettings(shared_memory=False).zenoh()
    assert off.get_json("transport/shared_memory/enabled") == "false"


def test_pool_larger_than_the_free_shared_memory_is_not_created(bus_settings, monkeypatch):
    monkeypatch.setattr(node_module, "_shm_free_bytes", lambda: 16 << 20)  # a 16 MiB /dev/shm
    message, cam = _put_one_frame(bus_settings, _frames(1, 320, 240)[0], shm_pool_mib=64)
    assert message is not None
    assert cam.stats.counter("shm_unavailable") == 1
    assert "16 MiB free, the pool needs 64 MiB" in cam.status().last_error
