"""The RealSense frame conversion on hand-built arrays: colour order, depth units, invalid pixels,
intrinsics, undistortion geometry, pose composition and input checks."""

import math

import numpy as np
import pytest

from trustnav_camera.convert import (
    StreamIntrinsics,
    distort,
    rgbd_from_realsense,
    undistortion,
)
from trustnav_camera.mount import CameraMount
from trustnav_schemas import codec
from trustnav_schemas.geometry import Pose, quaternion_from_yaw
from trustnav_schemas.messages import RgbdFrame

H, W = 30, 40
PINHOLE = StreamIntrinsics(width=W, height=H, fx=35.0, fy=36.0, ppx=19.7, ppy=14.2)
IDENTITY = Pose(position=(0.0, 0.0, 0.0))


def _pair(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    depth = rng.integers(1, 6000, (H, W), dtype=np.uint16)
    color = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    return depth, color


def _convert(depth, color, **overrides) -> RgbdFrame:
    args = dict(
        depth=depth,
        depth_scale_m=0.001,
        color=color,
        color_format="rgb8",
        intrinsics=PINHOLE,
        T_world_body=IDENTITY,
        mount=CameraMount(),
        stamp_ns=1_700_000_000_123_456_789,
        frame_id=7,
        camera="d455_test",
    )
    args.update(overrides)
    return rgbd_from_realsense(**args)


def test_bgr_is_reordered_and_rgb_kept() -> None:
    depth, color = _pair()
    as_rgb = _convert(depth, color, color_format="rgb8")
    as_bgr = _convert(depth, color, color_format="bgr8")
    np.testing.assert_array_equal(as_rgb.rgb, color)
    np.testing.assert_array_equal(as_bgr.rgb, color[..., ::-1])
    assert as_bgr.rgb.flags.c_contiguous


def test_uint16_keeps_device_units_and_zeros() -> None:
    depth, color = _pair()
    depth[3:6, 4:9] = 0
    frame = _convert(depth, color, depth_scale_m=0.0001)
    assert frame.depth.dtype == np.uint16
    np.testing.assert_array_equal(frame.depth, depth)
    assert frame.depth_scale_m == 0.0001
    metres = frame.depth_m()
    assert np.isnan(metres[3:6, 4:9]).all()
    np.testing.assert_allclose(metres[10, 10], depth[10, 10] * 0.0001, rtol=1e-6)


def test_float32_is_metres_with_nan_for_no_measurement() -> None:
    depth, color = _pair()
    depth[0, :] = 0
    frame = _convert(depth, color, depth_scale_m=0.001, depth_format="float32")
    assert frame.depth.dtype == np.float32
    assert frame.depth_scale_m == 1.0
    assert np.isnan(frame.depth[0]).all()
    valid = depth > 0
    np.testing.assert_allclose(frame.depth[valid], depth[valid] * 0.001, rtol=1e-6)
    assert not np.isnan(frame.depth[valid]).any()


def test_frame_fields_and_pinhole_intrinsics() -> None:
    depth, color = _pair()
    frame = _convert(depth, color)
    assert (frame.stamp_ns, frame.frame_id, frame.camera) == (
        1_700_000_000_123_456_789,
        7,
        "d455_test",
    )
    k = frame.intrinsics
    assert (k.width, k.height, k.fx, k.fy, k.cx, k.cy) == (W, H, 35.0, 36.0, 19.7, 14.2)
    # It is a valid message: it survives the bus codec.
    decoded = codec.decode(codec.encode(frame), RgbdFrame)
    np.testing.assert_array_equal(decoded.depth, frame.depth)


def test_output_never_aliases_the_sdk_buffers() -> None:
    depth, color = _pair()
    frame = _convert(depth, color)
    depth[:] = 0
    color[:] = 0
    assert frame.depth.any() and frame.rgb.any()


def test_pose_is_vehicle_pose_composed_with_mount() -> None:
    depth, color = _pair()
    body = Pose(position=(1.0, 2.0, 3.0), orientation=quaternion_from_yaw(math.pi / 2))
    mount = CameraMount(offset_m=(0.1, 0.0, -0.05))
    frame = _convert(depth, color, T_world_body=body, mount=mount)
    T = frame.T_world_camera.matrix()
    # Nose along world +y: the camera is 0.1 m further along +y and 5 cm lower.
    np.testing.assert_allclose(T[:3, 3], [1.0, 2.1, 2.95], atol=1e-9)
    # Optical z (forward) = world +y, optical x (right) = world +x, optical y (down) = world -z.
    np.testing.assert_allclose(T[:3, 2], [0.0, 1.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(T[:3, 0], [1.0, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(T[:3, 1], [0.0, 0.0, -1.0], atol=1e-9)


def _project_distorted(point, k: StreamIntrinsics) -> tuple[float, float]:
    """librealsense's rs2_project_point_to_pixel for brown_conrady, written out for one point."""
    x, y = point[0] / point[2], point[1] / point[2]
    k1, k2, p1, p2, k3 = k.coeffs
    r2 = x * x + y * y
    f = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2**3
    dx = x * f + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    dy = y * f + 2 * p2 * x * y + p1 * (r2 + 2 * y * y)
    return dx * k.fx + k.ppx, dy * k.fy + k.ppy


@pytest.mark.parametrize("point", [(0.5, 0.3, 1.0), (-0.4, -0.25, 1.0), (0.05, -0.3, 1.0)])
def test_undistortion_puts_points_where_the_pinhole_k_projects_them(point) -> None:
    k = StreamIntrinsics(
        width=W,
        height=H,
        fx=35.0,
        fy=36.0,
        ppx=19.7,
        ppy=14.2,
        model="brown_conrady",
        coeffs=(-0.12, 0.03, 0.004, -0.003, 0.0),
    )
    ud, vd = _project_distorted(point, k)
    depth = np.full((H, W), 1000, np.uint16)
    color = np.zeros((H, W, 3), np.uint8)
    # A 3x3 marker where the distorted camera sees the point.
    rows = slice(round(vd) - 1, round(vd) + 2)
    cols = slice(round(ud) - 1, round(ud) + 2)
    depth[rows, cols] = 4321
    color[rows, cols] = 255
    frame = _convert(depth, color, intrinsics=k)
    up = point[0] / point[2] * k.fx + k.ppx
    vp = point[1] / point[2] * k.fy + k.ppy
    assert frame.depth[round(vp), round(up)] == 4321
    assert (frame.rgb[round(vp), round(up)] == 255).all()
    # Depth and colour moved identically: still registered.
    np.testing.assert_array_equal(frame.depth == 4321, (frame.rgb == 255).all(axis=2))
    assert (frame.depth == 4321).sum() >= 4  # nearest neighbour: the marker is not spread thin


def test_rays_outside_the_sensor_are_invalid() -> None:
    k = StreamIntrinsics(
        width=W,
        height=H,
        fx=20.0,
        fy=20.0,
        ppx=19.5,
        ppy=14.5,
        model="inverse_brown_conrady",
        coeffs=(0.4, 0.0, 0.0, 0.0, 0.0),
    )
    depth, color = _pair()
    frame = _convert(depth, color, intrinsics=k, depth_format="float32")
    # Pincushion: the corners of the pinhole image look outside the sensor.
    assert np.isnan(frame.depth[0, 0]) and (frame.rgb[0, 0] == 0).all()
    # The centre pixel is where it was.
    assert frame.depth[14, 19] == pytest.approx(depth[14, 19] * 0.001, rel=1e-6)


def test_zero_coefficients_mean_no_resampling() -> None:
    k = StreamIntrinsics(
        width=W, height=H, fx=35.0, fy=36.0, ppx=19.7, ppy=14.2, model="inverse_brown_conrady"
    )
    assert not k.distorted
    depth, color = _pair()
    frame = _convert(depth, color, intrinsics=k)
    np.testing.assert_array_equal(frame.depth, depth)


def test_modified_brown_conrady_applies_tangential_terms_after_radial() -> None:
    coeffs = (0.1, 0.0, 0.01, 0.02, 0.0)
    x, y = np.array([0.3]), np.array([0.2])
    xm, ym = distort(x, y, "modified_brown_conrady", coeffs)
    xb, _ = distort(x, y, "brown_conrady", coeffs)
    # By hand: radial factor 1 + 0.1 * 0.13 = 1.013 -> (0.3039, 0.2026); then tangential.
    rx, ry = 0.3 * 1.013, 0.2 * 1.013
    r2 = rx * rx + ry * ry
    assert xm[0] == pytest.approx(rx + 2 * 0.01 * rx * ry + 0.02 * (r2 + 2 * rx * rx))
    assert ym[0] == pytest.approx(ry + 2 * 0.02 * rx * ry + 0.01 * (r2 + 2 * ry * ry))
    assert xb[0] != pytest.approx(xm[0], abs=1e-7)


def test_undistortion_is_cached_and_read_only() -> None:
    k = StreamIntrinsics(
        width=W,
        height=H,
        fx=35.0,
        fy=36.0,
        ppx=19.7,
        ppy=14.2,
        model="brown_conrady",
        coeffs=(0.05, 0, 0, 0, 0),
    )
    assert undistortion(k) is undistortion(k)
    assert not undistortion(k).source.flags.writeable
    assert not undistortion(k).outside.flags.writeable


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"depth": np.zeros((H, W), np.float32)}, "depth must be uint16"),
        ({"color": np.zeros((H, W - 1, 3), np.uint8)}, "color must be uint8"),
        ({"color": np.zeros((H, W, 4), np.uint8)}, "color must be uint8"),
        ({"depth_scale_m": 0.0}, "depth scale"),
        ({"depth_scale_m": float("nan")}, "depth scale"),
        ({"color_format": "yuyv"}, "color format"),
        ({"depth_format": "float16"}, "depth format"),
        (
            {"intrinsics": StreamIntrinsics(width=W + 1, height=H, fx=1, fy=1, ppx=0, ppy=0)},
            "intrinsics are for 41x30",
        ),
    ],
)
def test_bad_inputs_are_named(overrides, message) -> None:
    depth, color = _pair()
    args = {"depth": depth, "color": color, **overrides}
    with pytest.raises(ValueError, match=message):
        _convert(**args)


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"model": "kannala_brandt4"}, "distortion model 'kannala_brandt4' is not supported"),
        ({"fx": 0.0}, "fx must be a positive number"),
        ({"ppy": float("inf")}, "ppy must be finite"),
        ({"coeffs": (0.0, 0.0, 0.0)}, "5 finite coefficients"),
        ({"width": 0}, "size must be positive"),
    ],
)
def test_bad_intrinsics_are_named(fields, message) -> None:
    base = dict(width=W, height=H, fx=35.0, fy=36.0, ppx=19.7, ppy=14.2)
    with pytest.raises(ValueError, match=message):
        StreamIntrinsics(**{**base, **fields})
