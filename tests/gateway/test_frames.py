"""Frame conversions checked against values worked out by hand (NED/FRD <-> ENU/FLU)."""

import math

import numpy as np
import pytest

from trustnav_gateway import frames


def test_positions_and_velocities_swap_axes_and_flip_z():
    # 3 m north, 4 m east, 2 m above the origin (down = -2) is x=4 east, y=3 north, z=2 up.
    assert np.allclose(frames.ned_to_enu((3.0, 4.0, -2.0)), (4.0, 3.0, 2.0))
    assert np.allclose(frames.enu_to_ned((4.0, 3.0, 2.0)), (3.0, 4.0, -2.0))
    batch = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    assert np.allclose(frames.ned_to_enu(batch), [[0, 1, 0], [1, 0, 0], [0, 0, -1]])


def test_body_frd_to_flu_flips_y_and_z():
    # A roll rate to the right (FRD p > 0) stays p; a yaw rate clockwise seen from above (FRD r > 0)
    # is a negative FLU yaw rate.
    assert np.allclose(frames.frd_to_flu((0.1, 0.2, 0.3)), (0.1, -0.2, -0.3))
    assert np.allclose(frames.flu_to_frd(frames.frd_to_flu((0.1, 0.2, 0.3))), (0.1, 0.2, 0.3))


@pytest.mark.parametrize(
    ("yaw_ned", "yaw_enu"),
    [(0.0, math.pi / 2), (math.pi / 2, 0.0), (math.pi, -math.pi / 2), (-math.pi / 2, -math.pi)],
)
def test_yaw_conventions(yaw_ned, yaw_enu):
    # Heading north (NED 0) is ENU pi/2; east (NED pi/2) is ENU 0; south is -pi/2; west is pi.
    assert frames.wrap_angle(frames.yaw_ned_to_enu(yaw_ned) - yaw_enu) == pytest.approx(0.0)
    assert frames.wrap_angle(frames.yaw_enu_to_ned(yaw_enu) - yaw_ned) == pytest.approx(0.0)


def test_level_facing_north_is_quarter_turn_about_up():
    q = frames.attitude_ned_to_quaternion_enu(0.0, 0.0, 0.0)
    s = math.sqrt(0.5)
    assert np.allclose(q, (s, 0.0, 0.0, s))
    rotation = frames.quaternion_to_matrix(q)
    assert np.allclose(rotation @ [1, 0, 0], [0, 1, 0])  # nose points north
    assert np.allclose(rotation @ [0, 1, 0], [-1, 0, 0])  # left points west
    assert np.allclose(rotation @ [0, 0, 1], [0, 0, 1])  # FLU up is world up


def test_level_facing_east_is_identity():
    assert np.allclose(frames.attitude_ned_to_quaternion_enu(0.0, 0.0, math.pi / 2), (1, 0, 0, 0))


def test_roll_right_and_pitch_up_facing_east():
    # Facing east, a roll to the right (right wing down) is a rotation about +x (east) in FLU/ENU.
    q = frames.attitude_ned_to_quaternion_enu(0.3, 0.0, math.pi / 2)
    assert np.allclose(q, (math.cos(0.15), math.sin(0.15), 0.0, 0.0))
    right_wing = frames.quaternion_to_matrix(q) @ [0, -1, 0]
    assert right_wing[2] < 0.0
    # Nose up (NED pitch > 0): the nose gets a positive ENU z component.
    nose = frames.quaternion_to_matrix(frames.attitude_ned_to_quaternion_enu(0.0, 0.2, 0.0)) @ [
        1,
        0,
        0,
    ]
    assert nose[2] == pytest.approx(math.sin(0.2))
    assert nose[1] == pytest.approx(math.cos(0.2))  # and it still points north


def test_attitude_round_trip_and_unit_norm():
    rng = np.random.default_rng(0)
    for roll, pitch, yaw in rng.uniform([-1.0, -1.2, -3.1], [1.0, 1.2, 3.1], size=(50, 3)):
        q = frames.attitude_ned_to_quaternion_enu(roll, pitch, yaw)
        assert np.linalg.norm(q) == pytest.approx(1.0)
        assert q[0] >= 0.0
        back = frames.quaternion_enu_to_attitude_ned(q)
        assert np.allclose(back, (roll, pitch, yaw), atol=1e-9)


def test_quaternion_matrix_round_trip_in_every_branch():
    for roll, pitch, yaw in [(0, 0, 0), (math.pi - 0.01, 0, 0), (0, 1.5, 0), (0, 0, math.pi)]:
        rotation = frames.euler_zyx_to_matrix(roll, pitch, yaw)
        q = frames.matrix_to_quaternion(rotation)
        assert np.allclose(frames.quaternion_to_matrix(q), rotation, atol=1e-12)


def test_yaw_of_quaternion_matches_heading():
    # The ENU yaw of the body x axis equals yaw_ned_to_enu of the ArduPilot heading.
    for heading in (0.3, -2.0, 3.0):
        rotation = frames.quaternion_to_matrix(frames.attitude_ned_to_quaternion_enu(0, 0, heading))
        nose = rotation @ [1, 0, 0]
        assert frames.wrap_angle(math.atan2(nose[1], nose[0]) - frames.yaw_ned_to_enu(heading)) == (
            pytest.approx(0.0, abs=1e-12)
        )
