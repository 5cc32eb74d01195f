"""Pure conversion of one aligned RealSense colour + depth pair into an RgbdFrame.

Kept free of pyrealsense2 so it is tested here on hand-built arrays; realsense.py only copies the
SDK's buffers and intrinsics into these arguments.
"""

import functools
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from trustnav_camera.mount import CameraMount
from trustnav_schemas.geometry import Intrinsics, Pose
from trustnav_schemas.messages import RgbdFrame

#: librealsense distortion models (rs2_distortion names) that map a pinhole ray to a pixel the
#: way rs2_project_point_to_pixel does for them; the fisheye ones (ftheta, kannala_brandt4) are
#: not D455 streams and are refused.
PINHOLE_MODELS = ("none", "modified_brown_conrady", "inverse_brown_conrady", "brown_conrady")

#: coefficients below this are treated as zero (the device reports exact zeros for none).
_NEGLIGIBLE = 1e-9

ColorFormat = Literal["rgb8", "bgr8"]
DepthFormat = Literal["uint16", "float32"]


@dataclass(frozen=True)
class StreamIntrinsics:
    """rs2_intrinsics of the stream the pair is aligned to: size [px], focal lengths and principal
    point [px] (pixel centres at integers, as in librealsense), distortion model and its five
    coefficients (k1, k2, p1, p2, k3)."""

    width: int
    height: int
    fx: float
    fy: float
    ppx: float
    ppy: float
    model: str = "none"
    coeffs: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"intrinsics size must be positive, got {self.width}x{self.height}")
        for name in ("fx", "fy"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"intrinsics {name} must be a positive number, got {value}")
        for name in ("ppx", "ppy"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"intrinsics {name} must be finite, got {getattr(self, name)}")
        if self.model not in PINHOLE_MODELS:
            raise ValueError(
                f"distortion model {self.model!r} is not supported; expected one of {PINHOLE_MODELS}"
            )
        if len(self.coeffs) != 5 or not all(math.isfinite(c) for c in self.coeffs):
            raise ValueError(f"distortion needs 5 finite coefficients, got {self.coeffs}")

    @property
    def distorted(self) -> bool:
        """Whether pixels must be moved to make the image pinhole."""
        return self.model != "none" and any(abs(c) > _NEGLIGIBLE for c in self.coeffs)

    def pinhole(self) -> Intrinsics:
        """The pinhole intrinsics of the converted (undistorted) image: the same K."""
        return Intrinsics(
            width=self.width, height=self.height, fx=self.fx, fy=self.fy, cx=self.ppx, cy=self.ppy
        )


def distort(
    x: np.ndarray, y: np.ndarray, model: str, coeffs: tuple[float, ...]
) -> tuple[np.ndarray, np.ndarray]:
    """Normalised pinhole coordinates (x/z, y/z) -> normalised distorted image coordinates, as
    librealsense's rs2_project_point_to_pixel computes them for ``model``."""
    k1, k2, p1, p2, k3 = coeffs
    r2 = x * x + y * y
    radial = 1.0 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
    if model in ("modified_brown_conrady", "inverse_brown_conrady"):
        # librealsense applies the tangential terms to the radially distorted point here.
        x, y = x * radial, y * radial
        r2 = x * x + y * y
        return x + 2 * p1 * x * y + p2 * (r2 + 2 * x * x), y + 2 * p2 * x * y + p1 * (
            r2 + 2 * y * y
        )
    if model == "brown_conrady":
        return (
            x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
            y * radial + 2 * p2 * x * y + p1 * (r2 + 2 * y * y),
        )
    return x, y


@dataclass(frozen=True)
class Resampling:
    """Where each pixel of the pinhole image comes from: ``source`` (H*W,) flat indices of the
    nearest source pixel (row-major), ``outside`` the flat indices of output pixels whose ray
    falls outside the sensor (their source is a placeholder, they are filled as invalid)."""

    source: np.ndarray
    outside: np.ndarray


@functools.lru_cache(maxsize=4)
def undistortion(intrinsics: StreamIntrinsics) -> Resampling:
    """The resampling that makes ``intrinsics``' distorted image pinhole, computed once per stream.

    Nearest neighbour, for colour and depth alike: depth is never blended across an edge (which
    would invent points in mid-air) and both images move identically, so they stay registered.
    """
    k = intrinsics
    v, u = np.mgrid[0 : k.height, 0 : k.width].astype(np.float64)
    xd, yd = distort((u - k.ppx) / k.fx, (v - k.ppy) / k.fy, k.model, k.coeffs)
    su = np.rint(xd * k.fx + k.ppx).ravel()
    sv = np.rint(yd * k.fy + k.ppy).ravel()
    inside = (su >= 0) & (su < k.width) & (sv >= 0) & (sv < k.height)
    source = np.where(inside, sv * k.width + su, 0).astype(np.intp)
    outside = np.flatnonzero(~inside)
    source.setflags(write=False)
    outside.setflags(write=False)
    return Resampling(source, outside)


def _remap(image: np.ndarray, resampling: Resampling, fill: int | float) -> np.ndarray:
    """``image`` (H, W[, C]) resampled (a new array), ``fill`` where the ray left the sensor."""
    flat = image.reshape(resampling.source.size, *image.shape[2:])
    out = np.take(flat, resampling.source, axis=0)
    out[resampling.outside] = fill
    return out.reshape(image.shape)


def rgbd_from_realsense(
    depth: np.ndarray,
    depth_scale_m: float,
    color: np.ndarray,
    color_format: ColorFormat,
    intrinsics: StreamIntrinsics,
    T_world_body: Pose,
    mount: CameraMount,
    stamp_ns: int,
    frame_id: int,
    camera: str,
    depth_format: DepthFormat = "uint16",
) -> RgbdFrame:
    """One RgbdFrame from an aligned pair, posed at the vehicle's pose composed with the mount.

    depth: uint16 (H, W) in units of ``depth_scale_m`` [m], 0 = no measurement, aligned to the
    stream of ``intrinsics``. color: uint8 (H, W, 3) in ``color_format`` order. The result never
    shares memory with the inputs (SDK buffers are recycled once their frame is released); pixels
    are moved to a pinhole image with the same K when the stream is distorted. ``depth_format``
    "uint16" keeps the device's units (half the bytes on the bus), "float32" gives metres with NaN
    for no measurement. Raises ValueError naming the bad argument.
    """
    if depth.ndim != 2 or depth.dtype != np.uint16:
        raise ValueError(f"depth must be uint16 (H, W), got {depth.dtype} {depth.shape}")
    if color.dtype != np.uint8 or color.shape != (*depth.shape, 3):
        raise ValueError(
            f"color must be uint8 {(*depth.shape, 3)} like depth, got {color.dtype} {color.shape}"
        )
    if (intrinsics.width, intrinsics.height) != (depth.shape[1], depth.shape[0]):
        raise ValueError(
            f"intrinsics are for {intrinsics.width}x{intrinsics.height}, "
            f"images are {depth.shape[1]}x{depth.shape[0]}"
        )
    if not (math.isfinite(depth_scale_m) and depth_scale_m > 0):
        raise ValueError(f"depth scale must be a positive number of metres, got {depth_scale_m}")
    if color_format not in ("rgb8", "bgr8"):
        raise ValueError(f"color format must be 'rgb8' or 'bgr8', got {color_format!r}")
    if depth_format not in ("uint16", "float32"):
        raise ValueError(f"depth format must be 'uint16' or 'float32', got {depth_format!r}")

    if intrinsics.distorted:
        resampling = undistortion(intrinsics)
        rgb = _remap(color, resampling, 0)
        depth = _remap(depth, resampling, 0)
    else:
        rgb = np.array(color)
        depth = np.array(depth)
    if color_format == "bgr8":
        rgb = np.ascontiguousarray(rgb[..., ::-1])
    if depth_format == "float32":
        metres = depth.astype(np.float32) * np.float32(depth_scale_m)
        metres[depth == 0] = np.nan
        depth, depth_scale_m = metres, 1.0
    return RgbdFrame(
        stamp_ns=stamp_ns,
        camera=camera,
        frame_id=frame_id,
        rgb=rgb,
        depth=depth,
        depth_scale_m=float(depth_scale_m),
        intrinsics=intrinsics.pinhole(),
        T_world_camera=mount.T_world_camera(T_world_body),
    )
