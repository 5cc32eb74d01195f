"""Settings of the RealSense camera service (environment TRUSTNAV_REALSENSE_*, --config, flags).

Nested values use "__" in the environment, e.g. TRUSTNAV_REALSENSE_MOUNT__RPY_DEG='[0, 10, 0]'.
"""

from typing import Literal

from pydantic import Field, field_validator
from pydantic_settings import SettingsConfigDict

from trustnav_bus import ServiceSettings
from trustnav_camera.mount import CameraMount

#: frame rates the D455 offers for depth and colour together
D455_FPS = (5, 15, 30, 60)


class RealSenseSettings(ServiceSettings):
    """Which device, which streams, how the camera sits on the vehicle."""

    model_config = SettingsConfigDict(
        env_prefix="TRUSTNAV_REALSENSE_", extra="forbid", env_nested_delimiter="__"
    )

    camera: str = Field(
        default="d455_front", min_length=1, description="camera name in every RgbdFrame"
    )
    serial: str | None = Field(
        default=None, description="device serial number (None: the first device found)"
    )
    width: int = Field(default=640, ge=16, le=1280, description="[px] stream width")
    height: int = Field(default=480, ge=16, le=800, description="[px] stream height")
    fps: int = Field(default=30, description=f"[Hz] stream rate, one of {D455_FPS}")
    align_to: Literal["color", "depth"] = Field(
        default="color",
        description="align depth to the colour stream's geometry (default) or colour to depth's",
    )
    depth_format: Literal["uint16", "float32"] = Field(
        default="uint16", description="uint16 device units (half the bytes) or float32 metres"
    )
    mount: CameraMount = Field(
        default_factory=CameraMount, description="the imager on the body (FLU)"
    )
    max_pose_age_s: float = Field(
        default=0.25,
        gt=0,
        le=5,
        description="[s] frames whose newest vehicle pose is further than this from their capture "
        "time are dropped (counted), not published with a wrong pose",
    )
    frame_timeout_s: float = Field(
        default=2.0, gt=0, le=30, description="[s] wait for a frameset before reporting an error"
    )
    max_read_failures: int = Field(
        default=5,
        ge=1,
        description="consecutive failed reads (unplugged, stalled) after which the service exits "
        "with status 1, so its supervisor restarts it and the device is opened afresh",
    )

    @field_validator("fps")
    @classmethod
    def _d455_rate(cls, value: int) -> int:
        if value not in D455_FPS:
            raise ValueError(f"fps must be one of {D455_FPS}, got {value}")
        return value
