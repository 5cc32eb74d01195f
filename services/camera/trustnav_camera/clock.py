"""Frame timestamps in the camera's clock domain -> integer nanoseconds since the Unix epoch.

librealsense stamps each frame in milliseconds in one of three domains; the stack wants epoch ns on
the host clock (the clock VehicleState is stamped with), so frame and pose can be matched.
"""

from collections import deque

#: librealsense's rs2_timestamp_domain names.
DOMAINS = ("global_time", "system_time", "hardware_clock")

#: [ns] a hardware timestamp this far behind the previous one means the device clock restarted
#: (reset, or its 32-bit microsecond counter wrapped): the offset estimate starts over.
_RESTART_NS = 1_000_000_000


class FrameClock:
    """Maps (timestamp [ms], domain, host arrival time [ns]) to a capture stamp in epoch ns.

    - ``global_time``: the device clock already translated by librealsense into host time (ms since
      the epoch, the D400 default): used as it is.
    - ``system_time``: the host time at which the frame arrived (ms since the epoch): used as it is;
      later than the true capture by the USB transfer and processing latency.
    - ``hardware_clock``: the device's own counter, arbitrary origin. The offset to the host clock
      is the minimum of (arrival - device time) over the last ``window`` frames, i.e. assuming the
      fastest transfer in the window took no time: stamps are late by that minimum latency only
      (typically a few ms), and drift between the clocks is followed as the window slides.
    """

    def __init__(self, window: int = 256):
        if window < 1:
            raise ValueError(f"clock window must be at least 1 frame, got {window}")
        self._offsets: deque[int] = deque(maxlen=window)
        self._last_device_ns: int | None = None

    def to_epoch_ns(self, timestamp_ms: float, domain: str, arrival_ns: int) -> int:
        """The frame's capture time [ns since the epoch, host clock]."""
        if timestamp_ms != timestamp_ms or timestamp_ms < 0:  # NaN or negative
            raise ValueError(
                f"frame timestamp must be a non-negative number of ms, got {timestamp_ms}"
            )
        stamp_ns = round(timestamp_ms * 1e6)
        if domain in ("global_time", "system_time"):
            return stamp_ns
        if domain != "hardware_clock":
            raise ValueError(f"unknown timestamp domain {domain!r}; expected one of {DOMAINS}")
        if self._last_device_ns is not None and stamp_ns < self._last_device_ns - _RESTART_NS:
            self._offsets.clear()
        self._last_device_ns = stamp_ns
        self._offsets.append(arrival_ns - stamp_ns)
        return stamp_ns + min(self._offsets)
