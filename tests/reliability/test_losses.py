"""The distillation objective on hand-computed values (paper, "Training objective")."""

import numpy as np
import pytest
import torch
from skimage.metrics import structural_similarity

from trustnav_reliability.losses import (
    FeatureAdapters,
    LossConfig,
    distillation_loss,
    feature_imitation,
    hard_negative_l1,
    ssim,
)


def _map(values) -> torch.Tensor:
    return torch.tensor(values, dtype=torch.float32).view(1, 1, 1, -1)


def test_hard_negative_l1_weights_unsafe_pixels() -> None:
    # w = 1 + 4 (1 - M_T) = [5, 1]; sum w|d| = 5 * 0.5 = 2.5; sum w = 6.
    assert float(hard_negative_l1(_map([0.5, 1.0]), _map([0.0, 1.0]), 4.0)) == pytest.approx(
        2.5 / 6
    )
    # w = [3, 1]; |d| = [0.5, 1.0] -> (1.5 + 1.0) / 4.
    assert float(hard_negative_l1(_map([1.0, 0.0]), _map([0.5, 1.0]), 4.0)) == pytest.approx(0.625)
    # w_max = 0 is plain L1.
    assert float(hard_negative_l1(_map([1.0, 0.0]), _map([0.5, 1.0]), 0.0)) == pytest.approx(0.75)


def test_ssim_of_constant_maps_is_the_luminance_term() -> None:
    a = torch.full((1, 1, 16, 16), 0.2, dtype=torch.float64)
    b = torch.full((1, 1, 16, 16), 0.6, dtype=torch.float64)
    c1 = 0.01**2
    expected = (2 * 0.2 * 0.6 + c1) / (0.2**2 + 0.6**2 + c1)
    assert float(ssim(a, b)) == pytest.approx(expected, rel=1e-5)
    assert float(ssim(a, a)) == pytest.approx(1.0, abs=1e-6)


def test_ssim_matches_skimage() -> None:
    rng = np.random.default_rng(0)
    a = rng.uniform(0, 1, (40, 52))
    b = np.clip(a + rng.normal(0, 0.2, a.shape), 0, 1)
    expected = structural_similarity(
        a, b, data_range=1.0, gaussian_weights=True, sigma=1.5, use_sample_covariance=False
    )
    got = ssim(torch.tensor(a)[None, None], torch.tensor(b)[None, None])
    assert float(got) == pytest.approx(expected, abs=1e-6)


def test_ssim_rejects_tiny_maps() -> None:
    with pytest.raises(ValueError, match="11x11"):
        ssim(torch.zeros(1, 1, 8, 8), torch.zeros(1, 1, 8, 8))


def test_feature_imitation_is_cosine_dissimilarity() -> None:
    e0 = torch.zeros(1, 2, 2, 2)
    e0[:, 0] = 1.0
    e1 = torch.zeros(1, 2, 2, 2)
    e1[:, 1] = 1.0
    assert float(feature_imitation([e0], [e0 * 3])) == pytest.approx(0.0, abs=1e-6)
    assert float(feature_imitation([e0], [-e0])) == pytest.approx(2.0)
    assert float(feature_imitation([e0], [e1])) == pytest.approx(1.0)
    # Mean over levels; the teacher (4x4 constant) is resampled to the student's 2x2 grid.
    teacher = [torch.zeros(1, 2, 4, 4).index_fill_(1, torch.tensor([0]), 1.0), -e0]
    assert float(feature_imitation([e0, e0], teacher)) == pytest.approx((0.0 + 2.0) / 2)


def test_adapters_lift_each_level_to_teacher_width() -> None:
    adapters = FeatureAdapters((8, 16), teacher_dim=24)
    out = adapters((torch.zeros(2, 8, 6, 6), torch.zeros(2, 16, 3, 3)))
    assert [o.shape for o in out] == [(2, 24, 6, 6), (2, 24, 3, 3)]


def test_total_follows_the_paper() -> None:
    torch.manual_seed(0)
    s = torch.rand(2, 1, 16, 16)
    t = torch.rand(2, 1, 16, 16)
    cfg = LossConfig(w_feat=0.7, w_task=2.0, w_ssim=0.25, w_max=4.0)
    fs = [torch.randn(2, 4, 4, 4)]
    ft = [torch.randn(2, 4, 4, 4)]
    terms = distillation_loss(s, t, cfg, fs, ft)
    task = hard_negative_l1(s, t, 4.0)
    ssim_term = 1 - ssim(s, t)
    feat = feature_imitation(fs, ft)
    expected = 0.7 * feat + 2.0 * (0.75 * task + 0.25 * ssim_term)
    assert float(terms.total) == pytest.approx(float(expected), rel=1e-6)
    assert set(terms.as_floats()) == {"loss", "task", "ssim", "feat"}
    off = distillation_loss(s, t, cfg)
    assert off.feat is None and "feat" not in off.as_floats()
    assert float(off.total) == pytest.approx(float(2.0 * (0.75 * task + 0.25 * ssim_term)))


@pytest.mark.parametrize("bad", [{"w_ssim": 1.5}, {"w_task": 0.0}, {"w_feat": -1.0}, {"w_max": -2}])
def test_loss_config_rejects_bad_weights(bad) -> None:
    with pytest.raises(ValueError):
        LossConfig(**bad)
