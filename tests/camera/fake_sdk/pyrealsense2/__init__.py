"""A stand-in for pyrealsense2 with the calls trustnav_camera.realsense makes, shaped after the
documented Python API (not checked against a device: none is attached here).

It streams synthetic frames at the requested rate: depth 2.000 m (z16, scale 1 mm) with a 4x4
block of zeros at the top left, colour rgb8 with red = column, green = row, blue = 7. The colour
stream reports inverse_brown_conrady distortion (as D455s do); the depth stream none.
"""

import enum  # lower-case class names below are pyrealsense2's own
import os
import time
from types import SimpleNamespace

import numpy as np


class stream(enum.Enum):
    depth = 1
    color = 2


class format(enum.Enum):
    z16 = 1
    rgb8 = 2
    bgr8 = 3


class distortion(enum.Enum):
    none = 0
    brown_conrady = 1
    inverse_brown_conrady = 2


class timestamp_domain(enum.Enum):
    hardware_clock = 0
    system_time = 1
    global_time = 2


class camera_info(enum.Enum):
    name = 0
    serial_number = 1
    firmware_version = 2


COLOR_COEFFS = [-0.055, 0.065, -0.0008, 0.0007, -0.021]


class config:
    def __init__(self):
        self.streams = {}
        self.serial = None

    def enable_device(self, serial):
        self.serial = serial

    def enable_stream(self, which, width, height, fmt, fps):
        self.streams[which] = (width, height, fmt, fps)


class _Profile:
    def __init__(self, which, width, height, fmt):
        model = distortion.inverse_brown_conrady if which is stream.color else distortion.none
        self._fmt = fmt
        self._intrinsics = SimpleNamespace(
            width=width,
            height=height,
            fx=0.8 * width,
            fy=0.8 * width,
            ppx=(width - 1) / 2 + 0.3,
            ppy=(height - 1) / 2 - 0.2,
            model=model,
            coeffs=COLOR_COEFFS if which is stream.color else [0.0] * 5,
        )

    def as_video_stream_profile(self):
        return self

    def get_intrinsics(self):
        return self._intrinsics

    def format(self):
        return self._fmt


class _Frame:
    def __init__(self, data, profile, number, stamp_ms):
        self._data, self._profile, self._number, self._stamp_ms = data, profile, number, stamp_ms

    def __bool__(self):
        return True

    def get_data(self):
        return self._data

    def get_profile(self):
        return self._profile

    def get_timestamp(self):
        return self._stamp_ms

    def get_frame_timestamp_domain(self):
        return timestamp_domain.global_time

    def get_frame_number(self):
        return self._number


class _Frameset:
    def __init__(self, depth, color):
        self._depth, self._color = depth, color

    def get_depth_frame(self):
        return self._depth

    def get_color_frame(self):
        return self._color


class align:
    def __init__(self, target):
        self.target = target

    def process(self, frames):
        return frames


class _Device:
    def first_depth_sensor(self):
        return SimpleNamespace(get_depth_scale=lambda: 0.001)

    def get_info(self, what):
        return {
            camera_info.name: "Intel RealSense D455 (fake)",
            camera_info.serial_number: "000000000000",
            camera_info.firmware_version: "5.16.0.1",
        }[what]


class pipeline:
    def start(self, cfg):
        if set(cfg.streams) != {stream.depth, stream.color}:
            raise RuntimeError("fake: both depth and colour must be enabled")
        width, height, _, self._fps = cfg.streams[stream.depth]
        self._profiles = {
            which: _Profile(which, w, h, fmt) for which, (w, h, fmt, _) in cfg.streams.items()
        }
        self._size = (height, width)
        self._number = 0
        self._next = time.monotonic()
        return SimpleNamespace(get_device=_Device)

    def wait_for_frames(self, timeout_ms=5000):
        if self._number >= int(os.environ.get("FAKE_RS_FRAMES", "-1")) >= 0:
            time.sleep(timeout_ms / 1000)
            raise RuntimeError(f"Frame didn't arrive within {timeout_ms}")
        self._next += 1.0 / self._fps
        time.sleep(max(0.0, self._next - time.monotonic()))
        height, width = self._size
        depth = np.full((height, width), 2000, np.uint16)
        depth[:4, :4] = 0
        color = np.empty((height, width, 3), np.uint8)
        color[..., 0] = np.arange(width, dtype=np.uint8)[None, :]
        color[..., 1] = np.arange(height, dtype=np.uint8)[:, None]
        color[..., 2] = 7
        self._number += 1
        stamp_ms = time.time() * 1000.0 - 3.0  # captured 3 ms ago
        return _Frameset(
            _Frame(depth, self._profiles[stream.depth], self._number, stamp_ms),
            _Frame(color, self._profiles[stream.color], self._number, stamp_ms),
        )

    def stop(self):
        pass
