"""Training reads a real dataset directory, learns, checkpoints and resumes."""

import json

import numpy as np
import pytest
import torch

from trustnav_reliability.checkpoint import CheckpointError, load_student
from trustnav_reliability.config import StudentConfig
from trustnav_reliability.data import AugmentConfig, StudentDataset, augment, resize_sample
from trustnav_reliability.losses import LossConfig
from trustnav_reliability.train import TrainConfig, fit, lr_at, open_data


def _cfg(out, student: StudentConfig, **kw) -> TrainConfig:
    defaults = {
        "epochs": 6,
        "batch_size": 4,
        "lr": 3e-3,
        "warmup_steps": 2,
        "num_workers": 0,
        "progress": False,
        "device": "cpu",
        "student": student,
        "loss": LossConfig(),
    }
    return TrainConfig(out=out, **{**defaults, **kw})


def test_training_learns_and_writes_a_card(tiny_dataset, tmp_path, tiny_config) -> None:
    torch.manual_seed(0)
    data = open_data(tiny_dataset)
    assert data.info["train_samples"] == 12 and data.info["val_samples"] == 4
    out = tmp_path / "ckpt"
    card = fit(_cfg(out, tiny_config, epochs=8, lr=1e-2), data)
    history = card["history"]
    assert len(history) == 8
    first, last = history[0], history[-1]
    # Learning, not just running: the loss falls and the held-out scene's glass pane is found
    # (the untrained map is ~0.5 everywhere, IoU ~ the pane's share of the image).
    assert last["train"]["loss"] < 0.7 * first["train"]["loss"]
    assert last["val"]["mae"] < 0.8 * first["val"]["mae"]
    assert last["val"]["iou_tau_s"] > max(0.5, first["val"]["iou_tau_s"] + 0.3)
    assert "feat" not in last["train"]
    assert card["feature_term"].startswith("off")
    saved = json.loads((out / "model_card.json").read_text())
    assert saved["model_id"] == card["model_id"]
    assert saved["data"]["train_scenes"] == ["scene000", "scene001", "scene002"]
    assert len(saved["data"]["manifest_sha256"]) == 64
    assert saved["training"]["steps"] == 8 * 3
    assert set(saved["metrics"]["val"]) >= {"mae", "iou_tau_s", "recall", "ece"}
    model, _ = load_student(out)
    assert model.config == tiny_config


def test_resume_continues_the_run(tiny_dataset, tmp_path, tiny_config) -> None:
    data = open_data(tiny_dataset)
    out = tmp_path / "ckpt"
    fit(_cfg(out, tiny_config, epochs=1), data)
    with pytest.raises(CheckpointError, match="--resume"):
        fit(_cfg(out, tiny_config, epochs=2), data)
    card = fit(_cfg(out, tiny_config, epochs=2, resume=True), data)
    assert [h["epoch"] for h in card["history"]] == [1, 2]
    assert card["training"]["steps"] == 6
    other = StudentConfig(**{**tiny_config.to_dict(), "decoder_hidden_size": 8})
    with pytest.raises(CheckpointError, match="different student config"):
        fit(_cfg(out, other, epochs=3, resume=True), data)


def test_init_fine_tunes_from_a_checkpoint(tiny_dataset, tmp_path, tiny_config) -> None:
    data = open_data(tiny_dataset)
    base = tmp_path / "base"
    base_card = fit(_cfg(base, tiny_config, epochs=4, lr=1e-2), data)
    tuned_out = tmp_path / "tuned"
    tuned = fit(_cfg(tuned_out, tiny_config, epochs=1, lr=1e-3, init=base), data)
    # A fresh run of its own (one epoch, its own steps) that starts where the base run ended.
    assert [h["epoch"] for h in tuned["history"]] == [1]
    assert tuned["training"]["init_model_id"] == base_card["model_id"]
    assert [e["model_id"] for e in tuned["lineage"]] == [base_card["model_id"]]
    assert tuned["lineage"][0]["steps"] == base_card["training"]["steps"]
    again = fit(_cfg(tmp_path / "again", tiny_config, epochs=1, lr=1e-3, init=tuned_out), data)
    assert [e["model_id"] for e in again["lineage"]] == [tuned["model_id"], base_card["model_id"]]
    scratch = fit(_cfg(tmp_path / "scratch", tiny_config, epochs=1, lr=1e-3), data)
    assert tuned["history"][0]["val"]["mae"] < scratch["history"][0]["val"]["mae"]
    other = StudentConfig(**{**tiny_config.to_dict(), "decoder_hidden_size": 8})
    with pytest.raises(CheckpointError, match="config differs"):
        fit(_cfg(tmp_path / "other", other, epochs=1, init=base), data)
    with pytest.raises(ValueError, match="pick one"):
        _cfg(tmp_path / "x", tiny_config, init=base, resume=True)


def test_feature_teacher_turns_the_term_on(
    tiny_dataset, tmp_path, tiny_config, tiny_dinov2_dir
) -> None:
    data = open_data(tiny_dataset)
    cfg = _cfg(tmp_path / "ckpt", tiny_config, epochs=1, feature_teacher=tiny_dinov2_dir)
    card = fit(cfg, data)
    assert card["feature_term"].startswith("on: dinov2")
    assert 0.0 < card["history"][0]["train"]["feat"] <= 2.0


def test_vlm_teacher_replaces_stored_maps(
    tiny_dataset, tmp_path, tiny_config, tiny_clipseg_dir
) -> None:
    data = open_data(tiny_dataset)
    cfg = _cfg(
        tmp_path / "ckpt", tiny_config, epochs=1, max_steps=1, teacher=f"vlm:{tiny_clipseg_dir}"
    )
    card = fit(cfg, data)
    assert card["training"]["teacher"].startswith("vlm:")
    assert card["training"]["steps"] == 1


def test_flip_keeps_depth_teacher_and_material_aligned(make_sample) -> None:
    rng = np.random.default_rng(3)
    item = resize_sample(make_sample(rng), (64, 96))
    flipped = augment(item, AugmentConfig(hflip_p=1.0), np.random.default_rng(0))
    np.testing.assert_array_equal(np.isnan(flipped["depth"]), np.isnan(item["depth"])[:, ::-1])
    np.testing.assert_array_equal(flipped["teacher"], item["teacher"][:, ::-1])
    np.testing.assert_array_equal(flipped["material"], item["material"][:, ::-1])
    # Jitter changes colours but not the label.
    assert not np.array_equal(flipped["rgb"], item["rgb"][:, ::-1])


def test_resize_keeps_invalid_depth_invalid(make_sample) -> None:
    item = resize_sample(make_sample(np.random.default_rng(1)), (36, 54))
    assert item["rgb"].shape == (36, 54, 3) and item["depth"].shape == (36, 54)
    finite = item["depth"][np.isfinite(item["depth"])]
    assert finite.min() >= 1.0 and finite.max() <= 6.0  # no blend of NaN into a fake surface
    assert np.isnan(item["depth"]).any()


def test_student_dataset_is_reproducible_per_epoch(make_sample) -> None:
    samples = [make_sample(np.random.default_rng(i)) for i in range(2)]
    ds = StudentDataset(samples, (64, 96), AugmentConfig(), seed=5)
    a = ds[0]["rgb"].clone()
    assert torch.equal(ds[0]["rgb"], a)
    ds.set_epoch(1)
    assert not torch.equal(ds[0]["rgb"], a)
    assert ds[0]["teacher"].shape == (1, 64, 96)


def test_lr_schedule_warms_up_and_decays() -> None:
    cfg = TrainConfig(out="x", lr=1e-3, min_lr=1e-5, warmup_steps=10)
    assert lr_at(0, 100, cfg) == pytest.approx(1e-4)
    assert lr_at(9, 100, cfg) == pytest.approx(1e-3)
    assert lr_at(100, 100, cfg) == pytest.approx(1e-5)
    assert lr_at(10, 100, cfg) > lr_at(50, 100, cfg) > lr_at(90, 100, cfg)
    # A run shorter than ten warm-ups warms up over its first tenth.
    assert lr_at(0, 20, cfg) == pytest.approx(5e-4) and lr_at(2, 20, cfg) == pytest.approx(1e-3)
