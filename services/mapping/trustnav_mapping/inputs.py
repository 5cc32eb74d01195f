"""Checks and matching of the mapping service's inputs, kept apart from the bus so they are tested
without one: frames paired with their reliability maps, a gate against jumping poses, depth sanity.
"""

from __future__ import annotations

import math
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from trustnav_schemas.messages import ReliabilityMap, RgbdFrame


@dataclass(frozen=True)
class Pairing:
    """What the mapping loop integrates next: a frame, its reliability map (None: none came in
    time), how many older frames were passed over to get to it and how long it waited [s]."""

    frame: RgbdFrame
    reliability: ReliabilityMap | None
    skipped: int
    waited_s: float


class FrameMatcher:
    """Recent camera frames and reliability maps, paired by (camera, frame id).

    A reliability service that cannot keep up maps only some frames, so the mapping loop takes
    the newest frame that has its map rather than the newest frame: both services then work on
    the same frames. Filled from subscriber threads, read by the mapping loop; holds at most
    ``frame_capacity`` frames and ``map_capacity`` maps (the oldest go first)."""

    def __init__(self, frame_capacity: int = 8, map_capacity: int = 32) -> None:
        self._frames: OrderedDict[tuple[str, int], tuple[RgbdFrame, float]] = OrderedDict()
        self._maps: OrderedDict[tuple[str, int], ReliabilityMap] = OrderedDict()
        self._frame_capacity = frame_capacity
        self._map_capacity = map_capacity
        self._cond = threading.Condition()
        self.last_map_arrival: float | None = None

    def add_frame(self, frame: RgbdFrame) -> None:
        with self._cond:
            self._frames[(frame.camera, frame.frame_id)] = (frame, time.monotonic())
            while len(self._frames) > self._frame_capacity:
                self._frames.popitem(last=False)
            self._cond.notify_all()

    def add_map(self, reliability: ReliabilityMap) -> None:
        with self._cond:
            self._maps[(reliability.camera, reliability.source_frame_id)] = reliability
            while len(self._maps) > self._map_capacity:
                self._maps.popitem(last=False)
            self.last_map_arrival = time.monotonic()
            self._cond.notify_all()

    def flowing(self, within_s: float) -> bool:
        """A reliability map arrived within the last ``within_s`` seconds."""
        with self._cond:
            return (
                self.last_map_arrival is not None
                and time.monotonic() - self.last_map_arrival <= within_s
            )

    def next(self, wait_s: float, timeout_s: float) -> Pairing | None:
        """The next frame to integrate, waiting up to ``timeout_s`` for any frame.

        Returns the newest pending frame whose map has come; or, once the oldest pending frame
        has waited ``wait_s`` with no pending frame matched, the newest frame without a map.
        Frames older than the one returned are dropped (counted in ``skipped``); None when no
        frame came within ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while not self._frames:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                self._cond.wait(remaining)
            while True:
                keys = list(self._frames)
                matched = [k for k in keys if k in self._maps]
                if matched:
                    return self._take(keys, matched[-1], self._maps.pop(matched[-1]))
                oldest_arrival = self._frames[keys[0]][1]
                remaining = oldest_arrival + wait_s - time.monotonic()
                if remaining <= 0:
                    return self._take(keys, keys[-1], None)
                self._cond.wait(remaining)

    def _take(
        self, keys: list[tuple[str, int]], key: tuple[str, int], reliability: ReliabilityMap | None
    ) -> Pairing:
        position = keys.index(key)
        for older in keys[:position]:
            del self._frames[older]
        frame, arrival = self._frames.pop(key)
        return Pairing(frame, reliability, position, time.monotonic() - arrival)


@dataclass(frozen=True)
class GateDecision:
    accept: bool
    relocalised: bool = False
    reason: str = ""


class PoseGate:
    """Rejects camera poses that jump further than the vehicle can move.

    A pose is a jump when it moved more than max_speed_mps * dt + slack_m, or turned more than
    max_rate_rad_s * dt + slack_rad, since the last accepted pose. If ``confirm_frames`` jumped
    poses in a row agree with each other, the estimator has relocalised: that pose is accepted with
    ``relocalised`` set (the old map no longer lines up and must be dropped)."""

    def __init__(
        self,
        max_speed_mps: float = 10.0,
        max_rate_rad_s: float = 2 * math.pi,
        slack_m: float = 0.3,
        slack_rad: float = 0.3,
        confirm_frames: int = 5,
    ) -> None:
        self.max_speed_mps = max_speed_mps
        self.max_rate_rad_s = max_rate_rad_s
        self.slack_m = slack_m
        self.slack_rad = slack_rad
        self.confirm_frames = confirm_frames
        self._last: tuple[np.ndarray, int] | None = None
        self._candidate: tuple[np.ndarray, int] | None = None
        self._candidate_count = 0

    def check(self, T_world_camera: np.ndarray, stamp_ns: int) -> GateDecision:
        if self._last is None:
            self._last = (T_world_camera, stamp_ns)
            return GateDecision(True)
        motion = self._motion(self._last, T_world_camera, stamp_ns)
        if motion is None:
            self._last = (T_world_camera, stamp_ns)
            self._candidate, self._candidate_count = None, 0
            return GateDecision(True)
        if (
            self._candidate is not None
            and self._motion(self._candidate, T_world_camera, stamp_ns) is None
        ):
            self._candidate_count += 1
        else:
            self._candidate_count = 1
        self._candidate = (T_world_camera, stamp_ns)
        if self._candidate_count >= self.confirm_frames:
            self._last = (T_world_camera, stamp_ns)
            self._candidate, self._candidate_count = None, 0
            return GateDecision(True, relocalised=True, reason=f"relocalised after {motion}")
        return GateDecision(False, reason=motion)

    def _motion(self, previous: tuple[np.ndarray, int], T: np.ndarray, stamp_ns: int) -> str | None:
        """Why T is not reachable from ``previous`` in the time between them (None: it is)."""
        T0, t0 = previous
        dt = max(stamp_ns - t0, 0) * 1e-9
        distance = float(np.linalg.norm(T[:3, 3] - T0[:3, 3]))
        cos = (np.trace(T0[:3, :3].T @ T[:3, :3]) - 1.0) / 2.0
        angle = math.acos(min(1.0, max(-1.0, cos)))
        if distance > self.max_speed_mps * dt + self.slack_m:
            return f"pose jumped {distance:.2f} m in {dt:.3f} s"
        if angle > self.max_rate_rad_s * dt + self.slack_rad:
            return f"pose turned {math.degrees(angle):.0f} deg in {dt:.3f} s"
        return None


def depth_problem(depth: np.ndarray, min_valid_fraction: float, max_depth_m: float) -> str | None:
    """Why a float depth image (H, W) [m] is unusable (None: it is usable): too few finite
    readings in (0, max_depth_m]."""
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(depth) & (depth > 0) & (depth <= max_depth_m)
    fraction = float(valid.mean()) if depth.size else 0.0
    if fraction < min_valid_fraction:
        return f"only {100 * fraction:.1f}% of depth pixels are valid (need {100 * min_valid_fraction:.1f}%)"
    return None
