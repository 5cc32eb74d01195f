"""The fast ONNX Runtime path against the eager PyTorch reference, and frame-size handling."""

import numpy as np
import pytest
import torch

from trustnav_reliability.model import ReliabilityStudent
from trustnav_reliability.runtime import ReliabilityPredictor
from trustnav_schemas.concepts import reliability_patch_tokens


@pytest.fixture
def student(tiny_config) -> ReliabilityStudent:
    torch.manual_seed(0)
    model = ReliabilityStudent(tiny_config)
    # Non-trivial BatchNorm statistics, so eval-mode folding is exercised.
    model.train()
    with torch.no_grad():
        for _ in range(3):
            model(torch.randn(2, 3, 64, 96), torch.rand(2, 2, 64, 96))
    return model.eval()


def _frame(h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8)
    depth = rng.uniform(0.3, 8.0, size=(h, w)).astype(np.float32)
    depth[: h // 4] = np.nan
    return rgb, depth


def test_onnx_matches_eager(student, tmp_path) -> None:
    eager = ReliabilityPredictor(student, "tiny", backend="eager", device="cpu")
    fast = ReliabilityPredictor(student, "tiny", backend="onnx", onnx_path=tmp_path / "s.onnx")
    rgb, depth = _frame(64, 96)
    a, b = eager.predict(rgb, depth), fast.predict(rgb, depth)
    assert np.abs(a.reliability - b.reliability).max() < 1e-4
    assert np.abs(a.image_tokens - b.image_tokens).max() < 1e-3
    assert np.abs(a.reliability_tokens - b.reliability_tokens).max() < 1e-4
    assert a.image_token_grid == b.image_token_grid == (2, 3)


def test_predict_returns_map_at_frame_resolution(student) -> None:
    predictor = ReliabilityPredictor(student, "tiny", device="cpu")
    rgb, depth = _frame(120, 180)
    p = predictor.predict(rgb, depth)
    assert p.reliability.shape == (120, 180) and p.reliability.dtype == np.float32
    assert p.image_tokens.shape == (6, 32)
    # F_S is the schema's patch tokens of the network-resolution map.
    small = predictor.run_network(*[np.ascontiguousarray(x) for x in _resized(rgb, depth)])
    np.testing.assert_allclose(
        p.reliability_tokens, reliability_patch_tokens(small[0], (2, 3)), atol=2e-3
    )


def _resized(rgb, depth):
    import cv2

    return (
        cv2.resize(rgb, (96, 64), interpolation=cv2.INTER_AREA),
        cv2.resize(depth, (96, 64), interpolation=cv2.INTER_NEAREST),
    )


def test_lower_internal_resolution_keeps_weights(student) -> None:
    predictor = ReliabilityPredictor(student, "tiny", device="cpu", input_size=(32, 64))
    p = predictor.predict(*_frame(64, 96))
    assert p.reliability.shape == (64, 96)
    assert p.image_token_grid == (1, 2)
    assert torch.equal(
        predictor.student.decoder.classifier.weight, student.decoder.classifier.weight
    )


def test_predict_rejects_bad_frames(student) -> None:
    predictor = ReliabilityPredictor(student, "tiny", device="cpu")
    rgb, depth = _frame(64, 96)
    with pytest.raises(ValueError, match="uint8"):
        predictor.predict(rgb.astype(np.float32), depth)
    with pytest.raises(ValueError, match="does not match"):
        predictor.predict(rgb, depth[:10])


def test_unwritable_onnx_cache_falls_back_to_a_temp_dir(student, tmp_path, monkeypatch) -> None:
    blocker = tmp_path / "not-a-dir"
    blocker.write_text("")
    monkeypatch.setenv("XDG_CACHE_HOME", str(blocker))
    predictor = ReliabilityPredictor(student, "tiny", backend="onnx")
    assert predictor.predict(*_frame(64, 96)).reliability.shape == (64, 96)
