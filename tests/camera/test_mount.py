"""The camera mount: body (FLU) -> camera optical axes, angles, offset, validation."""

import math

import numpy as np
import pytest
from pydantic import ValidationError

from trustnav_camera.mount import CameraMount
from trustnav_schemas.geometry import Pose


def _axes(mount: CameraMount) -> np.ndarray:
    """Columns: optical x (right), y (down), z (forward) in the body frame."""
    return mount.T_body_camera()[:3, :3]


def test_level_camera_looks_forward_with_right_and_down() -> None:
    axes = _axes(CameraMount())
    np.testing.assert_allclose(axes[:, 2], [1, 0, 0], atol=1e-12)  # forward = body +x
    np.testing.assert_allclose(axes[:, 0], [0, -1, 0], atol=1e-12)  # right = body -y
    np.testing.assert_allclose(axes[:, 1], [0, 0, -1], atol=1e-12)  # down = body -z


def test_positive_pitch_looks_down_and_positive_yaw_looks_left() -> None:
    down = _axes(CameraMount(rpy_deg=(0.0, 30.0, 0.0)))[:, 2]
    np.testing.assert_allclose(down, [math.cos(math.radians(30)), 0, -0.5], atol=1e-12)
    left = _axes(CameraMount(rpy_deg=(0.0, 0.0, 90.0)))[:, 2]
    np.testing.assert_allclose(left, [0, 1, 0], atol=1e-12)


def test_positive_roll_turns_the_image_clockwise_seen_from_behind() -> None:
    # Rolling right (about the forward axis) makes the image's "right" point down-right.
    right = _axes(CameraMount(rpy_deg=(90.0, 0.0, 0.0)))[:, 0]
    np.testing.assert_allclose(right, [0, 0, -1], atol=1e-12)


def test_offset_is_the_translation_and_rotation_is_proper() -> None:
    mount = CameraMount(offset_m=(0.12, -0.03, 0.05), rpy_deg=(3.0, 12.0, -7.0))
    T = mount.T_body_camera()
    np.testing.assert_allclose(T[:3, 3], [0.12, -0.03, 0.05])
    np.testing.assert_allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-12)
    assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)
    np.testing.assert_allclose(T[3], [0, 0, 0, 1])


def test_world_pose_composes_body_then_mount() -> None:
    mount = CameraMount(offset_m=(0.2, 0.0, 0.0), rpy_deg=(0.0, 10.0, 0.0))
    body = Pose(position=(5.0, -1.0, 2.0), orientation=(math.cos(0.3), 0.0, 0.0, math.sin(0.3)))
    camera = mount.T_world_camera(body)
    np.testing.assert_allclose(camera.matrix(), body.matrix() @ mount.T_body_camera(), atol=1e-9)


def test_same_convention_as_the_simulated_camera() -> None:
    sim_camera = pytest.importorskip("trustnav_sim.sim_camera")
    sim = sim_camera.CameraMount(offset_m=(0.08, 0.0, 0.02), pitch_down_deg=8.0)
    real = CameraMount(offset_m=(0.08, 0.0, 0.02), rpy_deg=(0.0, 8.0, 0.0))
    np.testing.assert_allclose(real.T_body_camera(), sim.T_body_camera(), atol=1e-12)


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"rpy_deg": (0.0, 200.0, 0.0)}, "pitch must be within"),
        ({"offset_m": (float("nan"), 0.0, 0.0)}, "finite"),
        ({"offset_m": (0.0, 0.0)}, "offset_m"),
        ({"tilt": 3}, "tilt"),
    ],
)
def test_bad_mounts_are_rejected_with_the_field(fields, message) -> None:
    with pytest.raises(ValidationError, match=message):
        CameraMount(**fields)
