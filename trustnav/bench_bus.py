"""`trustnav bench bus`: latency and throughput of the real bus between two OS processes.

The parent publishes; a child process subscribes through trustnav_bus, decodes and validates each
message. Latency is one-way, from just before encoding to just after validation (both processes
read the same CLOCK_REALTIME). Two payloads: a ~1 KB Trajectory and a 640x480 RgbdFrame
(RGB uint8 + float32 depth, 2.1 MB). The bus settings come from the environment as for any
service, so `TRUSTNAV_BUS_SHARED_MEMORY=false trustnav bench bus` measures the TCP-only path.
"""

import json
import socket
import subprocess
import sys
import threading
import time

import numpy as np

from trustnav_bus import BusSettings, Node
from trustnav_schemas import keys
from trustnav_schemas.geometry import Intrinsics, Pose
from trustnav_schemas.messages import Goal, RgbdFrame, Trajectory

NAMESPACE = "bench"
END_GOAL_ID = 99
LATENCY, THROUGHPUT = 0, 1


def small_message(phase: int) -> Trajectory:
    """A Trajectory of about 1 KB encoded."""
    waypoints = np.linspace((0.0, 0.0, 1.0), (3.1, 0.0, 1.0), 32, dtype=np.float32)
    return Trajectory(
        stamp_ns=time.time_ns(),
        planner="bench",
        goal_id=phase,
        dt_s=0.1,
        waypoints=waypoints,
        velocities=np.zeros_like(waypoints),
    )


def frame_message(phase: int, index: int, rgb: np.ndarray, depth: np.ndarray) -> RgbdFrame:
    height, width = depth.shape
    return RgbdFrame(
        stamp_ns=time.time_ns(),
        camera="latency" if phase == LATENCY else "throughput",
        frame_id=index,
        rgb=rgb,
        depth=depth,
        intrinsics=Intrinsics(width=width, height=height, fx=380.0, fy=380.0, cx=319.5, cy=239.5),
        T_world_camera=Pose(position=(0.0, 0.0, 1.0), orientation=(0.5, -0.5, 0.5, -0.5)),
    )


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _receiver(endpoint: str) -> None:
    """Child process: subscribe, record arrival times, print a JSON summary on the end marker."""
    settings = BusSettings(
        connect=[endpoint], listen=[], namespaces=[NAMESPACE], instance="bench-sub"
    )
    records: dict[str, list[tuple[int, int]]] = {"small": [], "frame": []}
    lock = threading.Lock()
    done = threading.Event()

    def on_small(message: Trajectory) -> None:
        with lock:
            records["small"].append((message.goal_id, time.time_ns() - message.stamp_ns))

    def on_frame(message: RgbdFrame) -> None:
        now = time.time_ns()
        with lock:
            records["frame"].append(
                (LATENCY if message.camera == "latency" else THROUGHPUT, now - message.stamp_ns)
            )

    with Node("bench", settings, handle_signals=False) as node:
        node.subscribe(keys.PLANNER_TRAJECTORY.at(NAMESPACE), on_small, queue_size=8192)
        node.subscribe(keys.CAMERA_RGBD.at(NAMESPACE), on_frame, queue_size=64)
        node.subscribe(
            keys.PLANNER_GOAL.at(NAMESPACE),
            lambda g: done.set() if g.goal_id == END_GOAL_ID else None,
        )
        print("ready", flush=True)
        done.wait(timeout=300)
        time.sleep(0.2)
    with lock:
        print(
            json.dumps({kind: [[p, t] for p, t in rows] for kind, rows in records.items()}),
            flush=True,
        )


def _latency_stats(nanoseconds: list[int]) -> tuple[float, float]:
    values = np.array(nanoseconds, dtype=np.float64) / 1e6
    return float(np.percentile(values, 50)), float(np.percentile(values, 99))


def run(small: int = 2000, frames: int = 300, progress=None) -> dict:
    """Run the benchmark; returns the JSON object `trustnav bench bus --json` prints."""
    port = _free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    child = subprocess.Popen(
        [sys.executable, "-m", "trustnav.bench_bus", endpoint], stdout=subprocess.PIPE, text=True
    )
    settings = BusSettings(
        connect=[], listen=[endpoint], namespaces=[NAMESPACE], instance="bench-pub"
    )
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, (480, 640, 3), dtype=np.uint8)
    depth = rng.uniform(0.3, 8.0, (480, 640)).astype(np.float32)
    sent: dict[str, dict[int, tuple[int, float]]] = {"small": {}, "frame": {}}
    try:
        with Node("bench", settings, handle_signals=False) as node:
            if child.stdout.readline().strip() != "ready":
                raise RuntimeError("benchmark receiver did not start")
            small_pub = node.publisher(keys.PLANNER_TRAJECTORY.at(NAMESPACE))
            frame_pub = node.publisher(keys.CAMERA_RGBD.at(NAMESPACE))
            time.sleep(1.0)  # let the subscription routes settle
            for _ in range(20):  # warm-up, not recorded by phase
                small_pub.put(small_message(LATENCY + 10))
            # Latency phases: paced so that no message queues behind another.
            for _ in range(small):
                small_pub.put(small_message(LATENCY))
                time.sleep(0.001)
            for i in range(frames):
                frame_pub.put(frame_message(LATENCY, i, rgb, depth))
                time.sleep(0.008)
            if progress:
                progress("latency done")
            # Throughput phases: back to back.
            start = time.perf_counter()
            for _ in range(small):
                small_pub.put(small_message(THROUGHPUT))
            sent["small"][THROUGHPUT] = (small, time.perf_counter() - start)
            time.sleep(0.5)
            start = time.perf_counter()
            for i in range(frames):
                frame_pub.put(frame_message(THROUGHPUT, i, rgb, depth))
            sent["frame"][THROUGHPUT] = (frames, time.perf_counter() - start)
            time.sleep(1.0)
            node.publisher(keys.PLANNER_GOAL.at(NAMESPACE)).put(
                Goal(stamp_ns=time.time_ns(), goal_id=END_GOAL_ID, position=(0.0, 0.0, 0.0))
            )
            out, _ = child.communicate(timeout=60)
    finally:
        if child.poll() is None:
            child.kill()
    records = json.loads(out.strip().splitlines()[-1])
    result = {}
    for kind in ("small", "frame"):
        latencies = [t for phase, t in records[kind] if phase == LATENCY]
        received = sum(1 for phase, _ in records[kind] if phase == THROUGHPUT)
        n_sent, seconds = sent[kind][THROUGHPUT]
        if not latencies:
            raise RuntimeError(f"no {kind} message arrived: the bus did not connect")
        p50, p99 = _latency_stats(latencies)
        # Delivered rate: what arrived, over the publishing time of the back-to-back burst.
        last_latency_s = (
            max(t for phase, t in records[kind] if phase == THROUGHPUT) / 1e9 if received else 0.0
        )
        result[kind] = {
            "p50_ms": round(p50, 3),
            "p99_ms": round(p99, 3),
            "msgs_per_s": round(received / (seconds + last_latency_s), 1) if received else 0.0,
            "sent": n_sent,
            "received": received,
            "latency_samples": len(latencies),
        }
    return result


if __name__ == "__main__":
    _receiver(sys.argv[1])
