"""A tiny training run: the loss falls, the checkpoint loads, resume continues, bad inputs are named."""

import json

import numpy as np
import pytest
import torch

from trustnav_planner.checkpoint import CheckpointError, load_checkpoint
from trustnav_planner.model import DenoiserConfig
from trustnav_planner.train import TrainConfig, auxiliary_losses, sample_reliability, train

from .conftest import HEIGHT, R_EGO_CAMERA, WIDTH

TINY = dict(down_dims=(16, 32), n_groups=4, time_embed_dim=16, cond_embed_dim=16, attention_heads=2)


def _config(**kw) -> TrainConfig:
    base = dict(
        steps=150,
        batch_size=16,
        lr=2e-3,
        warmup_steps=10,
        val_every=25,
        checkpoint_every=75,
        val_batches=2,
        denoiser=DenoiserConfig(**TINY),
    )
    return TrainConfig(**{**base, **kw})


def test_training_loss_falls_and_checkpoint_round_trips(tiny_dataset, tmp_path) -> None:
    result = train(_config(), tiny_dataset, tmp_path / "ckpt", progress=False)
    first, last = result.history[0], result.history[-1]
    assert last["val"] < first["val"]
    assert last["diff"] < first["diff"] * 1.5  # noisy per-batch term: must not blow up
    ckpt = load_checkpoint(tmp_path / "ckpt")
    card = json.loads((tmp_path / "ckpt" / "model_card.json").read_text())
    assert card["steps"] == 150 and card["reliability_tokens_source"] == "teacher"
    assert ckpt.model.config.horizon == 16 and ckpt.model.config.n_reliability_tokens == 80
    assert ckpt.normalizer.representation == "ego"
    # resume: a longer run continues from step 150 instead of starting over
    more = train(_config(steps=175), tiny_dataset, tmp_path / "ckpt", progress=False)
    assert [h["step"] for h in more.history][-2:] == [150, 175]


def test_visual_only_delta_has_no_reliability_branch(tiny_dataset, tmp_path) -> None:
    train(
        _config(steps=5, val_every=5, variant="visual-only", representation="delta"),
        tiny_dataset,
        tmp_path / "v",
        progress=False,
    )
    ckpt = load_checkpoint(tmp_path / "v")
    assert ckpt.model.reliability_attn is None and ckpt.normalizer.representation == "delta"


def test_missing_features_and_bad_checkpoint_are_explained(tiny_dataset, tmp_path) -> None:
    with pytest.raises(FileNotFoundError, match="image_tokens"):
        train(
            _config(steps=1),
            tiny_dataset,
            tmp_path / "x",
            features_dir=tmp_path / "nowhere",
            progress=False,
        )
    with pytest.raises(CheckpointError, match="missing"):
        load_checkpoint(tmp_path)
    with pytest.raises(ValueError, match="variant"):
        TrainConfig(variant="nomad")


def test_safe_loss_prefers_reliable_half_of_the_image() -> None:
    t_ce = torch.eye(4)
    t_ce[:3, :3] = torch.tensor(R_EGO_CAMERA.T, dtype=torch.float32)
    safe_map = torch.ones(1, HEIGHT, WIDTH)
    safe_map[:, :, : WIDTH // 2] = 0.2  # image left = ego +y
    intr = torch.tensor([[20.0, 20.0, WIDTH / 2 - 0.5, HEIGHT / 2 - 0.5]])
    ahead = torch.linspace(1, 3, 8)
    left = torch.stack([ahead, 0.5 * ahead, torch.zeros(8)], -1)[None]
    right = torch.stack([ahead, -0.5 * ahead, torch.zeros(8)], -1)[None]
    behind = torch.stack([-ahead, torch.zeros(8), torch.zeros(8)], -1)[None]
    taus = {}
    for name, p in (("left", left), ("right", right)):
        taus[name] = sample_reliability(p, safe_map, intr, (WIDTH, HEIGHT), t_ce[None])
        assert bool(taus[name][1].all())
    assert torch.allclose(taus["left"][0], torch.tensor(0.2), atol=1e-5)
    assert torch.allclose(taus["right"][0], torch.tensor(1.0), atol=1e-5)
    _, in_front = sample_reliability(behind, safe_map, intr, (WIDTH, HEIGHT), t_ce[None])
    assert not bool(in_front.any())
    # Steering out of view is not a way out of the term: outside the image the border counts.
    far_left = torch.stack([ahead, 20.0 * ahead, torch.zeros(8)], -1)[None]
    tau_out, in_front = sample_reliability(far_left, safe_map, intr, (WIDTH, HEIGHT), t_ce[None])
    assert bool(in_front.all())
    assert torch.allclose(tau_out, torch.tensor(0.2), atol=1e-5)
    w = torch.ones(1)
    safe_left = auxiliary_losses(left, torch.zeros(1, 3), 0.1, "ego", w, taus["left"])["safe"]
    safe_right = auxiliary_losses(right, torch.zeros(1, 3), 0.1, "ego", w, taus["right"])["safe"]
    assert float(safe_left) == pytest.approx(0.8, abs=1e-5) and float(safe_right) == pytest.approx(
        0.0, abs=1e-5
    )


def test_auxiliary_terms() -> None:
    straight = torch.stack([torch.arange(6.0) * 0.1, torch.zeros(6), torch.zeros(6)], -1)[None]
    terms = auxiliary_losses(
        straight, torch.tensor([[1.0, 0.0, 0.0]]), 0.1, "ego", torch.ones(1), None
    )
    assert float(terms["smooth"]) == pytest.approx(0.0, abs=1e-10)
    assert float(terms["speed"]) == pytest.approx(0.0, abs=1e-8)
    assert float(terms["origin"]) == 0.0
    shifted = auxiliary_losses(straight + 1.0, torch.zeros(1, 3), 0.1, "delta", torch.ones(1), None)
    assert float(shifted["origin"]) == 0.0  # delta-path: no origin term
    assert float(shifted["speed"]) == pytest.approx(1.0, abs=1e-5)
    np.testing.assert_allclose(float(terms["safe"]), 0.0)
