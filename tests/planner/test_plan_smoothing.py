"""The published plan is a minimum-acceleration fit that starts where and how the vehicle is."""

import numpy as np

from trustnav_planner.plan import smooth_trajectory


def test_fit_removes_jitter_and_keeps_the_shape():
    rng = np.random.default_rng(0)
    t = np.arange(32) * 0.1
    clean = np.stack([t, 0.3 * np.sin(t), np.full_like(t, 1.5)], axis=1)
    noisy = clean + rng.normal(0.0, 0.03, clean.shape)
    fitted = smooth_trajectory(noisy, clean[0], np.array([1.0, 0.3, 0.0]), 0.1, 20.0)
    accel = lambda p: np.linalg.norm(np.diff(p, 2, axis=0), axis=1).max() / 0.01  # noqa: E731
    assert accel(noisy) > 8.0 and accel(fitted) < 2.0
    assert np.allclose(fitted[0], clean[0])
    assert np.abs(fitted - clean).max() < 0.1


def test_zero_weight_only_pins_the_start():
    points = np.arange(12, dtype=float).reshape(4, 3)
    fitted = smooth_trajectory(points, np.zeros(3), np.zeros(3), 0.1, 0.0)
    assert np.allclose(fitted[0], 0.0) and np.allclose(fitted[1:], points[1:])


def test_the_end_weight_keeps_where_the_plan_ends():
    # C_goal acts on the last waypoint only, so guidance leaves a kink there: a free fit takes
    # half of it back, the end weight keeps the end where guidance put it.
    t = np.arange(32) * 0.1
    sample = np.stack([1.2 * t, np.zeros_like(t), np.full_like(t, 1.5)], axis=1)
    sample[-1, 1] += 0.3
    v0 = np.array([1.2, 0.0, 0.0])
    free = smooth_trajectory(sample, sample[0], v0, 0.1, 20.0)
    kept = smooth_trajectory(sample, sample[0], v0, 0.1, 20.0, end_weight=1.0)
    assert np.linalg.norm(free[-1] - sample[-1]) > 0.1
    assert np.linalg.norm(kept[-1] - sample[-1]) < 0.03
    assert np.allclose(kept[0], sample[0])
