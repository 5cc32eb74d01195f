"""The simulated camera: mount geometry and frames rendered from a vehicle state."""

import math

import numpy as np
import pytest

from trustnav_schemas.geometry import Pose, quaternion_from_yaw
from trustnav_schemas.messages import RgbdFrame, VehicleState
from trustnav_sim.scene import Box, Light, Scene
from trustnav_sim.sim_camera import CameraMount, SimCamera


def _state(position, yaw: float) -> VehicleState:
    return VehicleState.example().model_copy(
        update={"pose": Pose(position=position, orientation=quaternion_from_yaw(yaw))}
    )


def test_level_mount_looks_along_the_body_x_axis():
    T = CameraMount(offset_m=(0.0, 0.0, 0.0), pitch_down_deg=0.0).T_body_camera()
    assert np.allclose(T[:3, :3] @ [0, 0, 1], [1, 0, 0])  # optical z = forward
    assert np.allclose(T[:3, :3] @ [1, 0, 0], [0, -1, 0])  # optical x = right
    assert np.allclose(T[:3, :3] @ [0, 1, 0], [0, 0, -1])  # optical y = down


def test_pitched_mount_looks_down():
    T = CameraMount(pitch_down_deg=30.0).T_body_camera()
    forward = T[:3, :3] @ [0, 0, 1]
    assert forward[2] == pytest.approx(-math.sin(math.radians(30.0)))


def test_bad_mount_is_refused():
    with pytest.raises(ValueError, match="pitch"):
        CameraMount(pitch_down_deg=90.0)


def test_frame_sees_a_wall_ahead_at_its_distance():
    wall = Box(center=(4.0, 0.0, 1.5), size=(0.2, 8.0, 3.0), yaw=0.0, material="diffuse")
    scene = Scene(
        name="wall",
        bounds=((-2.0, -5.0, 0.0), (6.0, 5.0, 3.5)),
        boxes=[wall],
        lights=[Light(position=(1.0, 0.0, 3.0), intensity=10.0)],
    )
    camera = SimCamera(
        scene,
        mount=CameraMount(offset_m=(0, 0, 0), pitch_down_deg=0),
    )
    frame = camera.frame(_state((0.0, 0.0, 1.5), 0.0), frame_id=3, stamp_ns=123)
    assert isinstance(frame, RgbdFrame) and frame.frame_id == 3 and frame.rgb.shape == (240, 320, 3)
    centre = frame.depth[100:140, 180:240]  # right of the band stereo cannot see
    assert np.nanmedian(centre) == pytest.approx(3.9, rel=0.05)  # wall face at x = 3.9
    assert np.allclose(frame.T_world_camera.matrix()[:3, :3] @ [0, 0, 1], [1, 0, 0], atol=1e-6)
