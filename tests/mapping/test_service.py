"""The mapping service as a real process on a real zenoh router: maps, queries, and bad input."""

import json
import subprocess
import sys
import time

import numpy as np
import pytest
from testutil import wait_until

from trustnav_bus import Node, RequestError
from trustnav_mapping.synthetic import BoxWorld, intrinsics_for, look_at
from trustnav_schemas import keys
from trustnav_schemas.geometry import Intrinsics, Pose
from trustnav_schemas.messages import (
    DistanceQuery,
    EsdfMap,
    ReliabilityMap,
    RgbdFrame,
    VehicleState,
)

NS = "uav1"
INSTANCE = "mapping-test"
WIDTH, HEIGHT = 160, 120
EYE = np.array([5.0, 7.5, 1.5])
GLASS = np.array([[7.0, 7.5, 1.5]])


def frame_and_map(frame_id: int, eye=EYE, stamp_ns=None, depth=None):
    K = intrinsics_for(WIDTH, HEIGHT)
    T = look_at(eye, eye + np.array([1.0, 0.0, 0.0]))
    true_depth, reliability = BoxWorld.room().render(K, HEIGHT, WIDTH, T)
    stamp_ns = stamp_ns or 1_700_000_000_000_000_000 + frame_id * 50_000_000
    frame = RgbdFrame(
        stamp_ns=stamp_ns,
        camera="front",
        frame_id=frame_id,
        rgb=np.zeros((HEIGHT, WIDTH, 3), np.uint8),
        depth=true_depth if depth is None else depth,
        intrinsics=Intrinsics(width=WIDTH, height=HEIGHT, fx=K[0], fy=K[1], cx=K[2], cy=K[3]),
        T_world_camera=Pose.from_matrix(T),
    )
    rmap = ReliabilityMap(
        stamp_ns=stamp_ns + 10_000_000,
        camera="front",
        source_frame_id=frame_id,
        source_stamp_ns=stamp_ns,
        reliability=(reliability * 255).astype(np.uint8),
        image_tokens=np.zeros((1, 4), np.float16),
        image_token_grid=(1, 1),
        reliability_tokens=np.zeros((1, 4), np.float16),
        reliability_token_grid=(1, 1),
        model_id="test-teacher",
    )
    return frame, rmap


@pytest.fixture
def mapping_service(router_endpoint, tmp_path):
    config = tmp_path / "mapping.json"
    config.write_text(
        json.dumps(
            {
                "reliability_wait_s": 0.5,
                "reliability_timeout_s": 30.0,
                "bus": {
                    "connect": [router_endpoint],
                    "namespaces": [NS],
                    "instance": INSTANCE,
                    "status_period_s": 0.2,
                },
            }
        )
    )
    process = subprocess.Popen(
        [sys.executable, "-m", "trustnav", "service", "mapping", "--config", str(config)]
    )
    yield process
    process.terminate()
    try:
        process.wait(timeout=10)
    except subprocess.TimeoutExpired:
        process.kill()


def test_service_maps_answers_queries_and_rejects_bad_input(mapping_service, bus_settings):
    maps: list[EsdfMap] = []
    statuses = []
    with Node("tester", bus_settings("tester"), handle_signals=False) as node:
        node.subscribe(keys.MAPPING_ESDF.at(NS), maps.append)
        node.subscribe(keys.status_key(NS, "mapping", INSTANCE), statuses.append)
        frames = node.publisher(keys.CAMERA_RGBD.at(NS))
        reliability = node.publisher(keys.RELIABILITY_MAP.at(NS))

        def counter(name):
            return statuses[-1].counters.get(name, 0) if statuses else 0

        assert wait_until(lambda: statuses, timeout=60), "the service never came up"
        time.sleep(0.5)  # let the service's subscriptions reach the router

        frame, rmap = frame_and_map(0)
        reliability.put(rmap)
        time.sleep(0.1)
        frames.put(frame)
        assert wait_until(lambda: maps, timeout=20)
        esdf = maps[-1]
        assert esdf.used_reliability and esdf.source_frame_id == 0
        assert esdf.hard.dtype == np.float16 and esdf.hard.shape == (80, 80, 30)

        reply = None
        for _ in range(20):
            try:
                reply = node.request(
                    keys.MAPPING_QUERY.at(NS),
                    DistanceQuery(stamp_ns=time.time_ns(), points=GLASS.astype(np.float32)),
                    timeout=1.0,
                )
                break
            except RequestError:
                time.sleep(0.1)
        assert reply is not None and reply.map_stamp_ns == frame.stamp_ns
        assert reply.hard[0] <= 0.1  # the glass pane is a hard obstacle

        def rejected(what, make, expect_map, why):
            name = f"rejected:{NS}/{what}"
            before, n_maps = counter(name), len(maps)
            make()
            assert wait_until(lambda: counter(name) > before, timeout=10), what
            # The status that counts the rejection says why.
            first = next(s for s in statuses if s.counters.get(name, 0) > before)
            assert why in (first.last_error or ""), (what, first.last_error)
            time.sleep(0.3)
            assert (len(maps) > n_maps) == expect_map, what

        def served_stamp():
            query = DistanceQuery(stamp_ns=time.time_ns(), points=GLASS.astype(np.float32))
            return node.request(keys.MAPPING_QUERY.at(NS), query, timeout=2.0).map_stamp_ns

        nan_frame, _ = frame_and_map(1, depth=np.full((HEIGHT, WIDTH), np.nan, np.float32))
        rejected("depth", lambda: frames.put(nan_frame), False, "0.0% of depth pixels are valid")
        jumped, _ = frame_and_map(2, eye=EYE + np.array([-3.0, 0.0, 0.0]))
        rejected("pose", lambda: frames.put(jumped), False, "pose jumped 3.00 m")
        # Both rejected frames left the last good map in service.
        assert served_stamp() == frame.stamp_ns
        small, small_map = frame_and_map(3)
        small_map = small_map.model_copy(update={"reliability": np.zeros((10, 10), np.uint8)})
        rejected(
            "reliability",
            lambda: (reliability.put(small_map), frames.put(small)),
            True,
            "is (10, 10), depth is (120, 160)",
        )
        assert not maps[-1].used_reliability  # the frame itself was mapped, depth only
        assert served_stamp() == small.stamp_ns
        # Garbage bytes on the camera key: counted by the bus, and the service keeps serving.
        raw = node.session.declare_publisher(keys.CAMERA_RGBD.at(NS).expr)
        for size in (1, 17, 4000):
            raw.put(np.random.default_rng(size).integers(0, 256, size, np.uint8).tobytes())
        # Maps are flowing now: a frame whose map comes after it waits for it.
        good, good_map = frame_and_map(4)
        frames.put(good)
        time.sleep(0.05)
        reliability.put(good_map)
        assert wait_until(lambda: maps[-1].source_frame_id == 4, timeout=10)
        assert maps[-1].used_reliability and served_stamp() == good.stamp_ns
        camera = keys.CAMERA_RGBD.at(NS).expr
        # Latest-only: garbage that arrives while another payload waits replaces it (dropped).
        assert wait_until(lambda: statuses[-1].streams[camera].decode_errors >= 1)
        assert (
            statuses[-1].streams[camera].decode_errors + statuses[-1].streams[camera].dropped >= 3
        )
        assert counter("frames_depth_only") >= 1

        # The grid follows the vehicle state (fresh and near the camera), not the camera.
        vehicle = EYE + np.array([0.55, 0.0, 0.0])
        state = VehicleState.example().model_copy(
            update={"stamp_ns": time.time_ns(), "pose": Pose(position=tuple(vehicle))}
        )
        node.publisher(keys.VEHICLE_STATE.at(NS)).put(state)
        time.sleep(0.2)
        followed, followed_map = frame_and_map(5)
        reliability.put(followed_map)
        frames.put(followed)
        assert wait_until(lambda: maps[-1].source_frame_id == 5, timeout=10)
        expected = (np.floor(vehicle / 0.1) - np.array([40, 40, 15]) + 0.5) * 0.1
        np.testing.assert_allclose(maps[-1].origin, expected, atol=1e-6)

        # A replay that starts over: stamps jump back, the map is reset and mapping goes on.
        restarted, restarted_map = frame_and_map(6, stamp_ns=1_600_000_000_000_000_000)
        reliability.put(restarted_map)
        frames.put(restarted)
        assert wait_until(lambda: maps[-1].source_frame_id == 6, timeout=10)
        assert wait_until(lambda: counter("source_restarts") == 1)
        assert mapping_service.poll() is None
