"""Recorder and replay as real processes on a real bus: a killed recorder loses at most ~1 s."""

import signal
import subprocess
import sys
import threading
import time

import pytest
from testutil import wait_until

from trustnav.recording.mcapfile import read
from trustnav_bus import BusSettings, Node
from trustnav_schemas import codec, keys
from trustnav_schemas.messages import Goal, RgbdFrame


def _publish_frames(node: Node, stop: threading.Event, sent: list[int]) -> None:
    publisher = node.publisher(keys.CAMERA_RGBD.at("uav1"))
    base = RgbdFrame.example()
    i = 0
    while not stop.is_set():
        stamp = time.time_ns()
        publisher.put(base.model_copy(update={"frame_id": i, "stamp_ns": stamp}))
        sent.append(stamp)
        i += 1
        time.sleep(0.02)


@pytest.mark.parametrize("how", ["sigterm", "sigkill"])
def test_recorder_loses_at_most_a_second(tmp_path, router_endpoint, bus_settings, how):
    path = tmp_path / "flight.mcap"
    recorder = subprocess.Popen(
        [sys.executable, "-m", "trustnav", "record", "-o", str(path), "--connect", router_endpoint]
    )
    stop, sent = threading.Event(), []
    with Node("camera", bus_settings("camera"), handle_signals=False) as node:
        assert wait_until(lambda: path.exists() and path.stat().st_size > 0, timeout=30)
        time.sleep(1.0)
        publisher = threading.Thread(target=_publish_frames, args=(node, stop, sent))
        publisher.start()
        time.sleep(3.0)
        killed_at = time.time_ns()
        recorder.send_signal(signal.SIGTERM if how == "sigterm" else signal.SIGKILL)
        recorder.wait(timeout=20)
        stop.set()
        publisher.join()
    target = path
    if how == "sigkill":
        target = tmp_path / "recovered.mcap"
        result = subprocess.run(
            [sys.executable, "-m", "trustnav", "record", "recover", str(path), "-o", str(target)],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert result.returncode == 0, result.stderr
    recording = read(target)
    assert not recording.truncated
    frames = [
        codec.decode(m.data, RgbdFrame)
        for key, m in recording.native_messages()
        if key.endswith("camera/rgbd")
    ]
    assert frames, "nothing recorded"
    newest = max(f.stamp_ns for f in frames)
    assert killed_at - newest <= 1.0e9, f"lost {(killed_at - newest) / 1e9:.2f} s"
    before_kill = [s for s in sent if s < newest]
    assert len(frames) >= 0.95 * len(before_kill)


def test_replay_publishes_recording_back_onto_keys(tmp_path, router_endpoint, bus_settings):
    from trustnav.recording.mcapfile import McapRecorder

    path = tmp_path / "goals.mcap"
    recorder = McapRecorder(path)
    start = time.time_ns()
    for i in range(5):
        goal = Goal(stamp_ns=start + i * 100_000_000, goal_id=i, position=(float(i), 0.0, 1.0))
        recorder.write(
            keys.PLANNER_GOAL.at("uav1").expr, codec.encode(goal), start + i * 100_000_000
        )
    recorder.close()
    received: list[tuple[float, Goal]] = []
    with Node("listener", bus_settings("listener"), handle_signals=False) as node:
        node.subscribe(
            keys.PLANNER_GOAL.at("uav1"), lambda g: received.append((time.monotonic(), g))
        )
        result = subprocess.run(
            [sys.executable, "-m", "trustnav", "replay", str(path), "--connect", router_endpoint],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert result.returncode == 0, result.stderr
        assert wait_until(lambda: len(received) == 5)
    assert [g.goal_id for _, g in received] == [0, 1, 2, 3, 4]
    span = received[-1][0] - received[0][0]
    assert 0.3 <= span <= 0.8  # recorded pace: 0.4 s between first and last


def test_a_recording_at_its_cap_is_finished_and_the_recorder_stays_up(tmp_path, router_endpoint):
    path = tmp_path / "capped.mcap"
    command = [sys.executable, "-m", "trustnav", "record", "-o", str(path)]
    recorder = subprocess.Popen(
        [*command, "--max-size-mb", "0.05", "--connect", router_endpoint],
        stderr=subprocess.PIPE,
        text=True,
    )
    stop, sent = threading.Event(), []
    settings = BusSettings(connect=[router_endpoint], instance="camera")
    with Node("camera", settings, handle_signals=False) as node:
        assert wait_until(lambda: path.exists() and path.stat().st_size > 0, timeout=30)
        publisher = threading.Thread(target=_publish_frames, args=(node, stop, sent))
        publisher.start()
        # The cap is checked once a second; the file is finished when recording stops.
        assert wait_until(lambda: not read(path).truncated, timeout=20)
        size = path.stat().st_size
        time.sleep(1.5)
        assert path.stat().st_size == size  # nothing written after the stop
        assert recorder.poll() is None  # still on the bus, saying why
        stop.set()
        publisher.join()
    recorder.send_signal(signal.SIGTERM)
    _, stderr = recorder.communicate(timeout=20)
    assert recorder.returncode == 0, stderr
    assert "recording stopped: the recording reached" in stderr
    frames = [m for key, m in read(path).native_messages() if key.endswith("camera/rgbd")]
    assert 0 < len(frames) < len(sent)


def test_a_failing_disk_stops_recording_and_keeps_what_was_written(
    tmp_path, bus_settings, monkeypatch, caplog
):
    from trustnav.recording import bus
    from trustnav.recording.mcapfile import McapRecorder

    real_write = McapRecorder.write
    calls = []

    def write(self, key_expr, payload, log_time_ns):
        calls.append(key_expr)
        if len(calls) > 5:
            raise OSError(28, "No space left on device")
        return real_write(self, key_expr, payload, log_time_ns)

    monkeypatch.setattr(McapRecorder, "write", write)
    stop, sent = threading.Event(), []
    path = tmp_path / "full.mcap"
    with Node("camera", bus_settings("camera"), handle_signals=False) as node:
        publisher = threading.Thread(target=_publish_frames, args=(node, stop, sent))
        publisher.start()
        try:
            recorder = bus.record(path, bus_settings("recorder"), duration_s=3.0)
        finally:
            stop.set()
            publisher.join()
    assert len(calls) == 6  # the failing write, then no more attempts
    assert sum(recorder.counts.values()) == 5
    recording = read(path)
    assert not recording.truncated
    assert len(recording.native_messages()) == 5
    assert "recording stopped: writing" in caplog.text and "No space left" in caplog.text
