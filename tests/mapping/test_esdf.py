"""Signed distance against an analytic box, and trilinear queries against a linear field."""

import numpy as np
import pytest

from trustnav_mapping.esdf import LocalEsdf, signed_distance
from trustnav_mapping.synthetic import Box, BoxWorld

RES = 0.1


def test_signed_distance_equals_analytic_box():
    occupied = np.zeros((30, 25, 14), dtype=bool)
    occupied[10:20, 5:15, 3:8] = True
    sdf = signed_distance(occupied, RES, truncation_m=1.0)
    # Occupied voxel centres span [10, 19] x [5, 14] x [3, 7] voxels: free voxels read their
    # distance to that box, occupied ones minus their depth below its shell.
    box = BoxWorld([Box((1.0, 0.5, 0.3), (1.9, 1.4, 0.7))])
    centres = np.stack(
        np.meshgrid(*[np.arange(n) * RES for n in occupied.shape], indexing="ij"), -1
    )
    expected = np.clip(box.signed_distance(centres.reshape(-1, 3)), -1.0, 1.0).reshape(
        occupied.shape
    )
    np.testing.assert_allclose(sdf, expected, atol=1e-5)
    assert sdf[15, 10, 5] < 0 < sdf[0, 0, 0]
    assert sdf[10, 10, 5] == pytest.approx(0.0)


def test_empty_and_full_layers():
    assert np.all(signed_distance(np.zeros((4, 4, 4), bool), RES, 2.0) == 2.0)
    assert np.all(signed_distance(np.ones((4, 4, 4), bool), RES, 2.0) == -2.0)


def test_query_interpolates_and_differentiates_a_linear_field():
    shape = (6, 5, 4)
    origin = np.array([1.0, -1.0, 0.5])
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in shape], indexing="ij"), -1)
    field = (idx * RES + origin) @ np.array([0.5, -2.0, 1.0]) + 0.25
    esdf = LocalEsdf(
        hard=field.astype(np.float32),
        soft=np.float32(2.0) * field.astype(np.float32),
        observed=np.ones(shape, bool),
        origin=origin,
        resolution_m=RES,
        truncation_m=2.0,
        stamp_ns=1,
        used_reliability=False,
    )
    points = origin + np.array([[0.13, 0.27, 0.05], [0.45, 0.35, 0.25], [0.0, 0.0, 0.0]])
    hard, soft, hard_grad, soft_grad = esdf.query(points)
    np.testing.assert_allclose(hard, points @ np.array([0.5, -2.0, 1.0]) + 0.25, atol=1e-5)
    np.testing.assert_allclose(soft, 2 * hard, atol=1e-5)
    np.testing.assert_allclose(hard_grad, np.tile([0.5, -2.0, 1.0], (3, 1)), atol=1e-4)
    np.testing.assert_allclose(soft_grad, np.tile([1.0, -4.0, 2.0], (3, 1)), atol=1e-4)
    outside = esdf.query(np.array([[100.0, 0.0, 0.0]]))
    assert np.isnan(outside[0][0]) and np.all(np.isnan(outside[2]))


def test_cropped_transform_equals_the_full_one():
    occupied = np.zeros((60, 50, 20), dtype=bool)
    occupied[20:26, 30:33, 4:15] = True
    occupied[28, 36, 2] = True  # the transform runs on [15:34, 25:42, 0:20] only
    cropped = signed_distance(occupied, RES, truncation_m=0.5)
    full = signed_distance(occupied, RES, truncation_m=50.0)  # margin covers the whole grid
    np.testing.assert_allclose(cropped, np.clip(full, -0.5, 0.5), atol=1e-6)
