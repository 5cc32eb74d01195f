"""MappingCore end to end: ESDF accuracy in a box world, and bad input leaving the map untouched."""

import numpy as np
import pytest
from threadpoolctl import threadpool_info

from trustnav_mapping.core import MappingCore, SingleThreaded


def test_fused_esdf_matches_true_distance_near_seen_surfaces(room, view):
    core = MappingCore()
    eye = np.array([3.0, 3.0, 1.5])
    for i, yaw in enumerate(np.linspace(0.0, 1.2, 6)):
        depth, m, K, T = view(room, eye, eye + np.array([np.cos(yaw), np.sin(yaw), -0.1]))
        esdf = core.update(depth, K, T, m, stamp_ns=i * 50_000_000, center=eye)
    assert esdf.hard.shape == (80, 80, 30) and esdf.used_reliability
    centres = esdf.origin + np.argwhere(esdf.observed) * esdf.resolution_m
    truth = room.signed_distance(centres, include_glass=False)
    near = np.abs(truth) < 1.0  # where a seen surface, not an unseen one, is nearest
    error = np.abs(esdf.hard[esdf.observed][near] - np.clip(truth[near], -2, 2))
    assert near.sum() > 1000
    assert np.median(error) <= 1.5 * esdf.resolution_m


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"T": np.full((4, 4), np.nan)}, "non-finite"),
        ({"m": np.ones((10, 10), np.float32)}, "reliability map has shape"),
        ({"depth": np.ones((5,), np.float32)}, "depth must be"),
        ({"K": (0.0, 1.0, 1.0, 1.0)}, "focal"),
    ],
)
def test_bad_input_is_rejected_and_the_map_is_untouched(room, view, change, message):
    core = MappingCore()
    eye = np.array([3.0, 3.0, 1.5])
    depth, m, K, T = view(room, eye, eye + np.array([1.0, 0.0, 0.0]))
    core.update(depth, K, T, m, stamp_ns=0)
    before = core.map.hard.copy(), core.map.last_seen.copy()
    args = {"depth": depth, "K": K, "T": T, "m": m} | change
    with pytest.raises(ValueError, match=message):
        core.update(args["depth"], args["K"], args["T"], args["m"], stamp_ns=1)
    np.testing.assert_array_equal(core.map.hard, before[0])
    np.testing.assert_array_equal(core.map.last_seen, before[1])


def test_the_core_runs_blas_and_opencv_on_one_thread_where_asked():
    import cv2

    cv2.setNumThreads(2)
    with SingleThreaded():
        blas = [pool for pool in threadpool_info() if pool["user_api"] == "blas"]
        assert blas and all(pool["num_threads"] == 1 for pool in blas)
        assert cv2.getNumThreads() == 1
    assert cv2.getNumThreads() == 2
