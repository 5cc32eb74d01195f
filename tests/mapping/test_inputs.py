"""Input checks of the service without a bus: pose gate, reliability matching, depth sanity."""

import threading
import time

import numpy as np

from trustnav_mapping.inputs import FrameMatcher, PoseGate, depth_problem
from trustnav_schemas.messages import ReliabilityMap, RgbdFrame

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


def frame(frame_id: int) -> RgbdFrame:
    return RgbdFrame.example().model_copy(update={"frame_id": frame_id})


def rmap(frame_id: int) -> ReliabilityMap:
    return ReliabilityMap.example().model_copy(update={"source_frame_id": frame_id})


def test_matcher_pairs_a_frame_with_a_map_that_comes_later():
    matcher = FrameMatcher()
    assert matcher.next(wait_s=0.1, timeout_s=0.01) is None and not matcher.flowing(1.0)
    matcher.add_frame(frame(0))
    threading.Timer(0.05, matcher.add_map, [rmap(0)]).start()
    started = time.monotonic()
    pairing = matcher.next(wait_s=2.0, timeout_s=0.1)
    assert pairing.frame.frame_id == 0 and pairing.reliability.source_frame_id == 0
    assert time.monotonic() - started < 1.0 and matcher.flowing(1.0)


def test_matcher_follows_the_frames_a_slow_reliability_service_maps():
    matcher = FrameMatcher()
    added = time.monotonic()
    for frame_id in (1, 2, 3, 4):
        matcher.add_frame(frame(frame_id))
    matcher.add_map(rmap(2))  # the reliability service only kept up with frame 2
    pairing = matcher.next(wait_s=0.05, timeout_s=0.1)
    assert (pairing.frame.frame_id, pairing.skipped) == (2, 1)
    late = matcher.next(wait_s=0.05, timeout_s=0.1)  # 3 and 4 get no map: the newest goes alone
    assert (late.frame.frame_id, late.reliability, late.skipped) == (4, None, 1)
    # Frame 3, the oldest pending one, waited the 0.05 s; frame 4 came a little after it.
    since_added = time.monotonic() - added
    assert since_added >= 0.05 and 0.0 <= late.waited_s <= since_added
    assert matcher.next(wait_s=0.05, timeout_s=0.01) is None


def test_depth_problem_names_too_few_valid_pixels():
    depth = np.full((10, 10), np.nan, np.float32)
    assert "0.0% of depth pixels" in depth_problem(depth, 0.01, 20.0)
    depth[0, :5] = 2.0
    assert depth_problem(depth, 0.01, 20.0) is None
    depth[0, :5] = 1e9  # garbage, not far-away free space
    assert depth_problem(depth, 0.01, 20.0) is not None
