"""Input checks of the service without a bus: pose gate, reliability matching, depth sanity."""

import threading
import time

import numpy as np

from trustnav_mapping.inputs import PoseGate, ReliabilityBuffer, depth_problem
from trustnav_schemas.messages import ReliabilityMap

SECOND = 1_000_000_000


def pose(x: float, yaw: float = 0.0) -> np.ndarray:
    T = np.eye(4)
    T[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
    T[0, 3] = x
    return T


def test_pose_gate_rejects_jumps_and_accepts_a_confirmed_relocalisation():
    gate = PoseGate(max_speed_mps=10.0, confirm_frames=3)
    assert gate.check(pose(0.0), 0).accept
    assert gate.check(pose(0.3), SECOND // 30).accept  # 9 m/s: possible
    decision = gate.check(pose(5.0), 2 * SECOND // 30)
    assert not decision.accept and "jumped" in decision.reason
    assert not gate.check(pose(0.0, yaw=3.0), 3 * SECOND // 30).accept  # turned 172 deg in 33 ms
    assert not gate.check(pose(5.0), 4 * SECOND // 30).accept
    assert not gate.check(pose(5.05), 5 * SECOND // 30).accept
    third = gate.check(pose(5.1), 6 * SECOND // 30)
    assert third.accept and third.relocalised
    assert gate.check(pose(5.2), 7 * SECOND // 30).accept


def test_reliability_buffer_matches_by_frame_and_times_out():
    buffer = ReliabilityBuffer(capacity=2)
    example = ReliabilityMap.example()
    assert buffer.wait_for("d455_front", 0, 0.01) is None and not buffer.flowing(1.0)
    threading.Timer(0.05, buffer.add, [example]).start()
    started = time.monotonic()
    assert buffer.wait_for("d455_front", 0, 2.0) is example
    assert time.monotonic() - started < 1.0 and buffer.flowing(1.0)
    for frame_id in (1, 2, 3):
        buffer.add(example.model_copy(update={"source_frame_id": frame_id}))
    assert buffer.wait_for("d455_front", 1, 0.0) is None  # evicted: capacity 2
    assert buffer.wait_for("d455_front", 3, 0.0).source_frame_id == 3
    assert buffer.wait_for("other_camera", 2, 0.0) is None


def test_depth_problem_names_too_few_valid_pixels():
    depth = np.full((10, 10), np.nan, np.float32)
    assert "0.0% of depth pixels" in depth_problem(depth, 0.01, 20.0)
    depth[0, :5] = 2.0
    assert depth_problem(depth, 0.01, 20.0) is None
    depth[0, :5] = 1e9  # garbage, not far-away free space
    assert depth_problem(depth, 0.01, 20.0) is not None
