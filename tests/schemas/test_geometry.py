"""The shared geometry helpers: the optical frame of a camera that yaws and pitches."""

import math

import numpy as np
import pytest

from trustnav_schemas.geometry import R_FLU_OPTICAL, Intrinsics, optical_pose


def test_the_optical_axes_in_the_flu_frame():
    # optical x (right) = -y (left), optical y (down) = -z (up), optical z (forward) = x
    np.testing.assert_array_equal(R_FLU_OPTICAL @ [1, 0, 0], [0, -1, 0])
    np.testing.assert_array_equal(R_FLU_OPTICAL @ [0, 1, 0], [0, 0, -1])
    np.testing.assert_array_equal(R_FLU_OPTICAL @ [0, 0, 1], [1, 0, 0])
    assert np.linalg.det(R_FLU_OPTICAL) == pytest.approx(1.0)
    with pytest.raises(ValueError):
        R_FLU_OPTICAL[0, 0] = 1.0  # shared by every service: read-only


@pytest.mark.parametrize(("yaw", "pitch"), [(0.0, 0.0), (0.7, 0.0), (-2.0, 0.4), (math.pi, -0.3)])
def test_optical_pose_looks_along_yaw_tilted_up_by_pitch(yaw, pitch):
    T = optical_pose([1.0, -2.0, 1.5], yaw, pitch)
    right, down, forward = T[:3, 0], T[:3, 1], T[:3, 2]
    cy, sy, cp, sp = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch)
    np.testing.assert_allclose(forward, [cy * cp, sy * cp, sp], atol=1e-12)
    np.testing.assert_allclose(right, [sy, -cy, 0.0], atol=1e-12)  # no roll: right stays level
    np.testing.assert_allclose(down, np.cross(forward, right), atol=1e-12)
    assert down[2] <= 0.0
    np.testing.assert_allclose(T[:3, 3], [1.0, -2.0, 1.5])
    np.testing.assert_allclose(T[3], [0.0, 0.0, 0.0, 1.0])


def test_intrinsics_give_the_projections_focal_lengths_and_centre():
    K = Intrinsics(width=64, height=48, fx=40.0, fy=41.0, cx=31.5, cy=23.5)
    assert K.focal_centre() == (40.0, 41.0, 31.5, 23.5)
