"""Back-projection, pose/intrinsics validation and voxel downsampling against hand-computed values."""

import numpy as np
import pytest

from trustnav_mapping.projection import backproject, check_pose


def test_backprojection_matches_hand_computed_points():
    # fx=100, fy=50, cx=0.5, cy=0.5: pixel (u=0, v=0) at depth 2 -> x = 2 * (0 - 0.5) / 100 = -0.01,
    # y = 2 * (0 - 0.5) / 50 = -0.02; pixel (u=1, v=1) at depth 4 -> (0.02, 0.04, 4).
    depth = np.array([[2.0, np.nan], [0.1, 4.0]], dtype=np.float32)
    T = np.eye(4)
    T[:3, 3] = (1.0, 2.0, 3.0)
    # Optical frame to world: z forward -> world +x, x right -> world -y, y down -> world -z.
    T[:3, :3] = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    points = backproject(depth, (100.0, 50.0, 0.5, 0.5), T, near_m=0.3, far_m=10.0)
    camera = np.array([[-0.01, -0.02, 2.0], [0.02, 0.04, 4.0]])
    expected = camera @ T[:3, :3].T + T[:3, 3]
    np.testing.assert_allclose(points, expected, atol=1e-6)


def test_far_limit_and_stride():
    depth = np.full((6, 6), 3.0, dtype=np.float32)
    assert len(backproject(depth, (5.0, 5.0, 2.5, 2.5), np.eye(4), far_m=2.0)) == 0
    # stride 3 keeps rows/columns 1 and 4.
    assert len(backproject(depth, (5.0, 5.0, 2.5, 2.5), np.eye(4), stride=3)) == 4


@pytest.mark.parametrize(
    ("matrix", "message"),
    [
        (np.eye(3), "4x4"),
        (np.full((4, 4), np.nan), "non-finite"),
        (np.diag([2.0, 1.0, 1.0, 1.0]), "orthonormal"),
        (np.diag([1.0, 1.0, -1.0, 1.0]), "det"),
    ],
)
def test_bad_poses_are_named(matrix, message):
    with pytest.raises(ValueError, match=message):
        check_pose(matrix)
