"""The CLIPSeg and DINOv2 teachers load from local directories and follow the paper's recipe."""

import numpy as np
import pytest
import torch

from trustnav_reliability.teachers import (
    CONCEPT_PROMPTS,
    ClipSegTeacher,
    Dinov2FeatureTeacher,
    load_reliability_teacher,
)
from trustnav_schemas.concepts import CONCEPT_WEIGHTS, ReliabilityTeacher


def _rgb(h: int = 40, w: int = 52) -> np.ndarray:
    return np.random.default_rng(0).integers(0, 256, size=(h, w, 3), dtype=np.uint8)


def test_clipseg_teacher_is_one_minus_weighted_max(tiny_clipseg_dir) -> None:
    teacher: ReliabilityTeacher = ClipSegTeacher(tiny_clipseg_dir, device="cpu")
    assert teacher.name == "vlm:clipseg"
    assert set(teacher.prompts) == set(CONCEPT_WEIGHTS)
    rgb = _rgb()
    scores = teacher.concept_scores(rgb)
    m = teacher.reliability(rgb)
    assert m.shape == rgb.shape[:2] and m.dtype == np.float32
    expected = 1.0 - np.max(np.stack([scores[c] * CONCEPT_WEIGHTS[c] for c in scores]), axis=0)
    np.testing.assert_allclose(m, expected, atol=1e-6)
    # Recompute one concept straight from the model: sigmoid of its logits, resized.
    inputs = teacher.processor(
        text=[CONCEPT_PROMPTS["glass"]], images=[rgb], padding=True, return_tensors="pt"
    )
    with torch.no_grad():
        logits = teacher.model(**inputs).logits.reshape(1, 1, 32, 32)
    glass = torch.nn.functional.interpolate(
        torch.sigmoid(logits), size=rgb.shape[:2], mode="bilinear", align_corners=False
    )[0, 0].numpy()
    np.testing.assert_allclose(scores["glass"], glass, atol=1e-5)


def test_clipseg_weights_bound_the_map(tiny_clipseg_dir) -> None:
    half = {name: 0.5 for name in CONCEPT_WEIGHTS}
    m = ClipSegTeacher(tiny_clipseg_dir, weights=half, device="cpu").reliability(_rgb())
    assert float(m.min()) >= 0.5 - 1e-6


def test_clipseg_single_prompt(tiny_clipseg_dir) -> None:
    teacher = ClipSegTeacher(tiny_clipseg_dir, prompts={"glass": "glass"}, device="cpu")
    assert teacher.reliability(_rgb(17, 23)).shape == (17, 23)


def test_teacher_spec_parsing(tiny_clipseg_dir, tmp_path) -> None:
    assert load_reliability_teacher("material") is None
    assert isinstance(load_reliability_teacher(f"vlm:{tiny_clipseg_dir}", "cpu"), ClipSegTeacher)
    with pytest.raises(ValueError, match="'material' or 'vlm:PATH'"):
        load_reliability_teacher("clip")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_reliability_teacher(f"vlm:{tmp_path / 'nope'}")
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match=r"no config\.json"):
        ClipSegTeacher(tmp_path / "empty")


def test_clipseg_rejects_bad_image(tiny_clipseg_dir) -> None:
    with pytest.raises(ValueError, match="uint8"):
        ClipSegTeacher(tiny_clipseg_dir, device="cpu").reliability(np.zeros((8, 8, 3), np.float32))


def test_dinov2_teacher_multiscale_features(tiny_dinov2_dir) -> None:
    teacher = Dinov2FeatureTeacher(tiny_dinov2_dir, device="cpu")
    assert teacher.layers == (1, 2, 3, 4)
    rgb = torch.from_numpy(_rgb(60, 90))[None].repeat(2, 1, 1, 1)
    assert teacher.input_size(60, 90) == (64, 88)
    maps = teacher.features(rgb)
    assert len(maps) == 4
    assert all(m.shape == (2, 24, 8, 11) for m in maps)
    # Levels differ (different blocks) and carry no gradient (frozen teacher).
    assert float((maps[0] - maps[3]).abs().mean()) > 1e-3
    assert not any(m.requires_grad for m in maps)


def test_dinov2_layer_validation(tiny_dinov2_dir) -> None:
    with pytest.raises(ValueError, match=r"1\.\.4"):
        Dinov2FeatureTeacher(tiny_dinov2_dir, layers=(2, 5), device="cpu")
