"""`trustnav bench mapping`: time full map updates on synthetic frames of a box world.

Frames are ray-cast on the fly (not timed) along a path that turns past a glass pane, so virtual
obstacles, free-space carving and both ESDF layers all do real work.
"""

from __future__ import annotations

import logging
import resource
import time

import numpy as np

from trustnav_mapping.config import MappingConfig
from trustnav_mapping.core import MappingCore, SingleThreaded
from trustnav_mapping.synthetic import BoxWorld, intrinsics_for, look_at

log = logging.getLogger(__name__)

RESOLUTIONS = ((320, 240), (640, 480))
WARMUP_FRAMES = 3


def camera_path(n: int) -> list[np.ndarray]:
    """n camera poses (4x4) flying along y at 1.5 m, yawing between the pillar and the glass."""
    poses = []
    for i in range(n):
        s = i / max(n - 1, 1)
        eye = np.array([3.5 + 1.0 * s, 3.0 + 4.0 * s, 1.5])
        yaw = 0.2 + 0.8 * np.sin(2 * np.pi * s)
        poses.append(look_at(eye, eye + np.array([np.cos(yaw), np.sin(yaw), -0.05])))
    return poses


def time_updates(
    width: int, height: int, frames: int, config: MappingConfig
) -> tuple[np.ndarray, np.ndarray, dict[str, float]]:
    """(wall, cpu, stages): float (frames,) milliseconds per MappingCore.update at width x height
    (the process CPU time is what a loaded machine distorts least), and the median wall
    milliseconds of each of its stages (MappingCore.stage_ms)."""
    world = BoxWorld.room()
    K = intrinsics_for(width, height)
    core = MappingCore(config)
    wall, cpu = [], []
    stages: dict[str, list[float]] = {}
    for i, T in enumerate(camera_path(frames + WARMUP_FRAMES)):
        depth, reliability = world.render(K, height, width, T)
        started, started_cpu = time.perf_counter(), time.process_time()
        core.update(depth, K, T, reliability, stamp_ns=i * 33_333_333)
        if i >= WARMUP_FRAMES:
            wall.append((time.perf_counter() - started) * 1e3)
            cpu.append((time.process_time() - started_cpu) * 1e3)
            for name, ms in core.stage_ms.items():
                stages.setdefault(name, []).append(ms)
    medians = {name: round(float(np.median(ms)), 2) for name, ms in stages.items()}
    return np.array(wall), np.array(cpu), medians


def run_bench(frames: int = 40, edt_threads: int = 1) -> dict:
    """{"update_ms": {"WxH": {"p50", "p95"}}, "peak_rss_mb", "update_cpu_ms", "stage_ms_p50",
    "grid", "resolution_m"} on the default grid (update_ms and the stages are wall time)."""
    config = MappingConfig(edt_threads=edt_threads)
    result: dict = {"update_ms": {}, "update_cpu_ms": {}, "stage_ms_p50": {}}
    for width, height in RESOLUTIONS:
        log.info("timing %d updates at %dx%d", frames, width, height)
        with SingleThreaded():  # as the service runs
            wall, cpu, stages = time_updates(width, height, frames, config)
        size = f"{width}x{height}"
        for name, ms in (("update_ms", wall), ("update_cpu_ms", cpu)):
            result[name][size] = {
                "p50": round(float(np.percentile(ms, 50)), 2),
                "p95": round(float(np.percentile(ms, 95)), 2),
            }
        result["stage_ms_p50"][size] = stages
    result["peak_rss_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)
    result["grid"] = list(config.local_shape)
    result["resolution_m"] = config.resolution_m
    return result
