"""Thin adapter around pyrealsense2: opens a D455 and hands out aligned colour + depth pairs.

pyrealsense2 is an optional extra (`trustnav-camera[realsense]`); it is imported only here, when a
camera is opened, so the package and its conversion work (and are tested) without it.
"""

import logging
import time
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from trustnav_camera.convert import ColorFormat, StreamIntrinsics

log = logging.getLogger(__name__)

INSTALL_HINT = (
    "pyrealsense2 is not installed: install the camera package's realsense extra, "
    "pip install 'trustnav-camera[realsense]' (from a checkout: pip install -e 'services/camera[realsense]')"
)


class CameraUnavailable(RuntimeError):
    """The camera cannot be used: the SDK is missing, no device is connected, or it stopped."""


def import_pyrealsense2() -> Any:
    """The pyrealsense2 module, or CameraUnavailable saying which extra to install."""
    try:
        import pyrealsense2
    except ImportError as error:
        raise CameraUnavailable(f"{INSTALL_HINT} ({error})") from None
    return pyrealsense2


def _enum_name(value: Any) -> str:
    """'inverse_brown_conrady' from pyrealsense2's distortion.inverse_brown_conrady (and alike)."""
    return str(value).rsplit(".", 1)[-1]


@dataclass(frozen=True)
class AlignedPair:
    """One aligned frameset. The arrays are views of SDK buffers, kept alive by ``frames``: convert
    them (which copies) and drop the pair promptly, the SDK's frame pool is small."""

    depth: np.ndarray  # uint16 (H, W), units of depth_scale_m, 0 = no measurement
    color: np.ndarray  # uint8 (H, W, 3)
    color_format: ColorFormat
    intrinsics: StreamIntrinsics  # of the stream aligned to
    depth_scale_m: float
    timestamp_ms: float
    timestamp_domain: str
    arrival_ns: int  # [ns since the epoch] host time when the frameset was received
    frame_number: int
    frames: Any = field(repr=False, default=None)  # the aligned frameset owning the buffers


class RealSenseCamera:
    """A started RealSense pipeline with depth (z16) and colour (rgb8) at one size and rate."""

    def __init__(
        self,
        serial: str | None,
        width: int,
        height: int,
        fps: int,
        align_to: Literal["color", "depth"] = "color",
    ):
        rs = import_pyrealsense2()
        self._rs = rs
        self._align_to = align_to
        config = rs.config()
        if serial:
            config.enable_device(serial)
        config.enable_stream(rs.stream.depth, width, height, rs.format.z16, fps)
        config.enable_stream(rs.stream.color, width, height, rs.format.rgb8, fps)
        self._pipeline = rs.pipeline()
        try:
            profile = self._pipeline.start(config)
        except RuntimeError as error:
            which = f"serial {serial}" if serial else "any device"
            raise CameraUnavailable(
                f"cannot start RealSense ({which}, depth+colour {width}x{height} at {fps} Hz): {error}"
            ) from None
        device = profile.get_device()
        self.depth_scale_m = float(device.first_depth_sensor().get_depth_scale())
        self.description = {
            "name": device.get_info(rs.camera_info.name),
            "serial": device.get_info(rs.camera_info.serial_number),
            "firmware": device.get_info(rs.camera_info.firmware_version),
        }
        self._align = rs.align(rs.stream.color if align_to == "color" else rs.stream.depth)
        self._intrinsics: StreamIntrinsics | None = None
        log.info("RealSense %s started, depth scale %.6f m", self.description, self.depth_scale_m)

    def read(self, timeout_s: float) -> AlignedPair:
        """The next aligned pair; RuntimeError (from the SDK) when none arrives within timeout_s."""
        frames = self._pipeline.wait_for_frames(round(timeout_s * 1000))
        arrival_ns = time.time_ns()
        aligned = self._align.process(frames)
        depth, color = aligned.get_depth_frame(), aligned.get_color_frame()
        if not depth or not color:
            raise RuntimeError("frameset without both depth and colour")
        target = color if self._align_to == "color" else depth
        if self._intrinsics is None:
            k = target.get_profile().as_video_stream_profile().get_intrinsics()
            self._intrinsics = StreamIntrinsics(
                width=k.width,
                height=k.height,
                fx=k.fx,
                fy=k.fy,
                ppx=k.ppx,
                ppy=k.ppy,
                model=_enum_name(k.model),
                coeffs=tuple(float(c) for c in k.coeffs),
            )
            log.info("stream intrinsics %s", self._intrinsics)
        is_bgr = color.get_profile().format() == self._rs.format.bgr8
        return AlignedPair(
            depth=np.asanyarray(depth.get_data()),
            color=np.asanyarray(color.get_data()),
            color_format="bgr8" if is_bgr else "rgb8",
            intrinsics=self._intrinsics,
            depth_scale_m=self.depth_scale_m,
            timestamp_ms=float(target.get_timestamp()),
            timestamp_domain=_enum_name(target.get_frame_timestamp_domain()),
            arrival_ns=arrival_ns,
            frame_number=int(target.get_frame_number()),
            frames=aligned,
        )

    def close(self) -> None:
        self._pipeline.stop()
