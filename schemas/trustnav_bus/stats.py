"""Counters, rates and latency windows of one service instance, turned into ServiceStatus.

Thread-safe: zenoh callbacks, worker threads and the service loop all report here.
"""

import threading
import time
from collections import deque

import numpy as np

from trustnav_schemas.messages import LatencyStats, ServiceStatus, StreamStats


class _Stream:
    __slots__ = ("count", "decode_errors", "direction", "dropped", "out_of_order", "window")

    def __init__(self, direction: str):
        self.direction = direction
        self.count = 0
        self.decode_errors = 0
        self.dropped = 0
        self.out_of_order = 0
        self.window: deque[float] = deque(maxlen=4096)


class LatencyWindow:
    """The last ``size`` observations of one timed quantity, in milliseconds."""

    def __init__(self, lock: threading.Lock, size: int = 512):
        self._lock = lock
        self._values: deque[float] = deque(maxlen=size)

    def observe(self, milliseconds: float) -> None:
        with self._lock:
            self._values.append(float(milliseconds))

    def summary(self) -> LatencyStats | None:
        with self._lock:
            values = np.array(self._values, dtype=np.float64)
        if values.size == 0:
            return None
        return LatencyStats(
            p50=float(np.percentile(values, 50)),
            p95=float(np.percentile(values, 95)),
            max=float(values.max()),
            n=int(values.size),
        )


class NodeStats:
    """Everything a ServiceStatus reports, accumulated since start."""

    #: a decode error younger than this marks the service degraded
    DEGRADED_WINDOW_S = 5.0

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._streams: dict[str, _Stream] = {}
        self._latencies: dict[str, LatencyWindow] = {}
        self._counters: dict[str, int] = {}
        self._notes: dict[str, str] = {}
        self._state: str | None = None
        self.last_error: str | None = None
        self._last_error_time = -1e9
        self._started = time.monotonic()

    def _stream(self, key: str, direction: str) -> _Stream:
        stream = self._streams.get(key)
        if stream is None:
            stream = self._streams[key] = _Stream(direction)
        return stream

    def message(self, key: str, direction: str) -> None:
        """One message used (in) or published (out) on ``key``."""
        now = time.monotonic()
        with self._lock:
            stream = self._stream(key, direction)
            stream.count += 1
            stream.window.append(now)

    def decode_error(self, key: str, reason: str) -> None:
        with self._lock:
            self._stream(key, "in").decode_errors += 1
            self.last_error = f"{key}: {reason}"
            self._last_error_time = time.monotonic()

    def dropped(self, key: str, n: int = 1) -> None:
        with self._lock:
            self._stream(key, "in").dropped += n

    def out_of_order(self, key: str) -> None:
        with self._lock:
            self._stream(key, "in").out_of_order += 1

    def count(self, name: str, n: int = 1) -> None:
        """Add ``n`` to a service-specific counter."""
        with self._lock:
            self._counters[name] = self._counters.get(name, 0) + n

    def counter(self, name: str) -> int:
        with self._lock:
            return self._counters.get(name, 0)

    def latency(self, name: str) -> LatencyWindow:
        """The latency window ``name`` (created on first use); ``.observe(ms)`` to add."""
        with self._lock:
            window = self._latencies.get(name)
            if window is None:
                window = self._latencies[name] = LatencyWindow(threading.Lock())
            return window

    def note(self, name: str, value: str) -> None:
        """A service-specific fact shown in the status (model id, supervisor state…)."""
        with self._lock:
            self._notes[name] = str(value)

    def error(self, reason: str) -> None:
        """Record a service error (not tied to a key)."""
        with self._lock:
            self.last_error = reason
            self._last_error_time = time.monotonic()

    def set_state(self, state: str | None) -> None:
        """Force 'degraded' or 'error' (None: derive from recent errors)."""
        if state not in (None, "ok", "degraded", "error"):
            raise ValueError(f"unknown service state {state!r}")
        with self._lock:
            self._state = state

    def status(
        self, *, service: str, instance: str, namespaces: list[str], period_s: float
    ) -> ServiceStatus:
        now = time.monotonic()
        with self._lock:
            streams = {}
            for key, s in self._streams.items():
                recent = sum(1 for t in s.window if now - t <= period_s)
                streams[key] = StreamStats(
                    direction=s.direction,
                    count=s.count,
                    rate_hz=recent / period_s,
                    decode_errors=s.decode_errors,
                    dropped=s.dropped,
                    out_of_order=s.out_of_order,
                )
            counters = dict(self._counters)
            notes = dict(self._notes)
            state = self._state
            if state is None:
                state = "degraded" if now - self._last_error_time < self.DEGRADED_WINDOW_S else "ok"
            last_error = self.last_error
            latency_windows = dict(self._latencies)
        latencies = {
            name: s for name, w in latency_windows.items() if (s := w.summary()) is not None
        }
        return ServiceStatus(
            stamp_ns=time.time_ns(),
            service=service,
            instance=instance,
            namespaces=namespaces,
            uptime_s=now - self._started,
            state=state,
            streams=streams,
            latencies_ms=latencies,
            counters=counters,
            notes=notes,
            last_error=last_error,
        )
