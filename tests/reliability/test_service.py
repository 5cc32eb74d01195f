"""The reliability service as a real process on a real zenoh router: maps, status, bad input."""

import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest
import torch
from testutil import wait_until

from trustnav_bus import Node
from trustnav_reliability.checkpoint import save_student
from trustnav_reliability.model import ReliabilityStudent
from trustnav_schemas import keys
from trustnav_schemas.geometry import Intrinsics, Pose
from trustnav_schemas.messages import ReliabilityMap, RgbdFrame

NAMESPACES = ["uav1", "uav2"]
INSTANCE = "reliability-test"


def make_frame(frame_id: int, width: int = 96, height: int = 64) -> RgbdFrame:
    rng = np.random.default_rng(frame_id)
    depth = rng.uniform(0.5, 6.0, size=(height, width)).astype(np.float32)
    depth[:, :8] = np.nan
    return RgbdFrame(
        stamp_ns=1_700_000_000_000_000_000 + frame_id * 33_000_000,
        camera="front",
        frame_id=frame_id,
        rgb=rng.integers(0, 256, size=(height, width, 3), dtype=np.uint8),
        depth=depth,
        intrinsics=Intrinsics(
            width=width, height=height, fx=60.0, fy=60.0, cx=width / 2, cy=height / 2
        ),
        T_world_camera=Pose(position=(0.0, 0.0, 1.0), orientation=(1.0, 0.0, 0.0, 0.0)),
    )


@pytest.fixture
def reliability_service(router_endpoint, tmp_path, tiny_config):
    torch.manual_seed(0)
    ckpt = tmp_path / "ckpt"
    save_student(ckpt, ReliabilityStudent(tiny_config).eval(), {"note": "test"})
    config = tmp_path / "reliability.json"
    config.write_text(
        json.dumps(
            {
                "checkpoint": str(ckpt),
                "backend": "onnx",
                "bus": {
                    "connect": [router_endpoint],
                    "namespaces": NAMESPACES,
                    "instance": INSTANCE,
                    "status_period_s": 0.2,
                },
            }
        )
    )
    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path / "cache")}
    process = subprocess.Popen(
        [sys.executable, "-m", "trustnav_reliability.cli", "service", "--config", str(config)],
        env=env,
    )
    yield process
    process.terminate()
    try:
        process.wait(timeout=10)
    except subprocess.TimeoutExpired:
        process.kill()


def test_service_publishes_maps_and_survives_bad_frames(reliability_service, bus_settings) -> None:
    maps: dict[str, list[ReliabilityMap]] = {ns: [] for ns in NAMESPACES}
    statuses = []
    with Node(
        "tester", bus_settings("tester", namespaces=NAMESPACES), handle_signals=False
    ) as node:
        for ns in NAMESPACES:
            node.subscribe(keys.RELIABILITY_MAP.at(ns), maps[ns].append)
        node.subscribe(keys.status_key("uav1", "reliability", INSTANCE), statuses.append)
        cameras = {ns: node.publisher(keys.CAMERA_RGBD.at(ns)) for ns in NAMESPACES}
        assert wait_until(lambda: statuses, timeout=90), "the service never came up"
        time.sleep(0.5)  # let the service's subscriptions reach the router

        cameras["uav1"].put(make_frame(0))
        cameras["uav2"].put(make_frame(1, width=120, height=80))
        assert wait_until(lambda: maps["uav1"] and maps["uav2"], timeout=30)
        m = maps["uav1"][-1]
        assert m.source_frame_id == 0 and m.camera == "front"
        assert m.source_stamp_ns == make_frame(0).stamp_ns
        assert m.reliability.shape == (64, 96) and m.reliability.dtype == np.uint8
        assert m.image_tokens.dtype == np.float16 and m.image_tokens.shape == (6, 32)
        assert m.image_token_grid == m.reliability_token_grid == (2, 3)
        assert m.reliability_tokens.shape == (6, 64)
        assert m.model_id.startswith("mitb0-depth-")
        # The frame's camera geometry travels with its map (the planner ranks plans by it).
        assert m.intrinsics == make_frame(0).intrinsics
        assert m.T_world_camera == make_frame(0).T_world_camera
        assert maps["uav2"][-1].reliability.shape == (80, 120)

        # Too small for the network: rejected with its reason and counted; nothing published.
        n_maps = len(maps["uav1"])
        cameras["uav1"].put(make_frame(2, width=20, height=16))
        assert wait_until(
            lambda: statuses[-1].counters.get("rejected:uav1/frame", 0) >= 1, timeout=10
        )
        assert "size 20x16" in (statuses[-1].last_error or "")
        # Garbage on the camera key: the bus counts it, the service keeps serving.
        raw = node.session.declare_publisher(keys.CAMERA_RGBD.at("uav1").expr)
        for size in (1, 33, 5000):
            raw.put(np.random.default_rng(size).integers(0, 256, size, np.uint8).tobytes())
        cameras["uav1"].put(make_frame(3))
        assert wait_until(lambda: maps["uav1"][-1].source_frame_id == 3, timeout=20)
        assert len(maps["uav1"]) == n_maps + 1
        camera = keys.CAMERA_RGBD.at("uav1").expr
        assert wait_until(
            lambda: (
                statuses[-1].streams[camera].decode_errors + statuses[-1].streams[camera].dropped
                >= 1
            ),
            timeout=10,
        )
        assert wait_until(lambda: statuses[-1].latencies_ms["latency_ms"].n >= 3, timeout=10)
        assert statuses[-1].notes["model"] == m.model_id
        assert reliability_service.poll() is None
