"""The student's shapes, depth handling and the torch F_S tokens against the schema's numpy ones."""

import numpy as np
import pytest
import torch

from trustnav_reliability.config import StudentConfig
from trustnav_reliability.model import (
    PatchTokenPool,
    ReliabilityStudent,
    encode_depth,
    normalize_rgb,
)
from trustnav_schemas.concepts import reliability_patch_tokens


def test_student_shapes_and_range(tiny_config: StudentConfig) -> None:
    torch.manual_seed(0)
    model = ReliabilityStudent(tiny_config).eval()
    h, w = tiny_config.input_height, tiny_config.input_width
    rgb = normalize_rgb(torch.randint(0, 256, (2, h, w, 3), dtype=torch.uint8), tiny_config)
    depth = torch.rand(2, h, w) * 5
    depth[:, :10] = float("nan")
    with torch.no_grad():
        out = model(rgb, encode_depth(depth, tiny_config))
    gh, gw = tiny_config.token_grid
    assert out.reliability.shape == (2, 1, h, w)
    assert float(out.reliability.min()) >= 0.0 and float(out.reliability.max()) <= 1.0
    assert out.image_tokens.shape == (2, gh * gw, tiny_config.hidden_sizes[-1])
    assert out.reliability_tokens.shape == (2, gh * gw, 64)
    assert [f.shape[1] for f in out.features] == list(tiny_config.hidden_sizes)
    assert out.features[-1].shape[-2:] == (gh, gw)
    assert torch.isfinite(out.reliability).all()


def test_default_config_is_mit_b0_with_paper_grid() -> None:
    config = StudentConfig()
    assert config.hidden_sizes == (32, 64, 160, 256) and config.depths == (2, 2, 2, 2)
    assert config.token_grid == (8, 10)  # 240x320 at stride 32, padded convs round up
    model = ReliabilityStudent(config).eval()
    with torch.no_grad():
        out = model(torch.zeros(1, 3, 240, 320), torch.zeros(1, 2, 240, 320))
    assert out.image_tokens.shape == (1, 80, 256)
    assert out.features[-1].shape[-2:] == (8, 10)


def test_depth_changes_the_output(tiny_config: StudentConfig) -> None:
    """Depth really is fused: changing only the depth changes the map."""
    torch.manual_seed(0)
    model = ReliabilityStudent(tiny_config).eval()
    h, w = tiny_config.input_height, tiny_config.input_width
    rgb = torch.randn(1, 3, h, w)
    near = encode_depth(torch.full((1, h, w), 1.0), tiny_config)
    holes = encode_depth(torch.full((1, h, w), float("nan")), tiny_config)
    with torch.no_grad():
        a = model(rgb, near).reliability
        b = model(rgb, holes).reliability
    assert float((a - b).abs().max()) > 1e-4


def test_encode_depth_handles_invalid_explicitly(tiny_config: StudentConfig) -> None:
    depth = torch.tensor([[[float("nan"), 0.0, -1.0, float("inf"), 0.05, 1.0, 10.0, 50.0]]])
    enc = encode_depth(depth, tiny_config)
    assert torch.isfinite(enc).all()
    np.testing.assert_array_equal(enc[0, 1, 0].numpy(), [0, 0, 0, 0, 1, 1, 1, 1])
    # inverse encoding: min/d clipped to [min, max] -> 1 at <= 0.1 m, 0.1 at 1 m, 0.01 at >= 10 m
    np.testing.assert_allclose(enc[0, 0, 0].numpy(), [0, 0, 0, 0, 1.0, 0.1, 0.01, 0.01], rtol=1e-6)
    linear = StudentConfig(depth_encoding="linear")
    enc = encode_depth(depth, linear)
    np.testing.assert_allclose(enc[0, 0, 0].numpy(), [0, 0, 0, 0, 0.01, 0.1, 1.0, 1.0], rtol=1e-6)


def test_normalize_rgb_uses_config_statistics(tiny_config: StudentConfig) -> None:
    rgb = torch.full((1, 2, 2, 3), 255, dtype=torch.uint8)
    out = normalize_rgb(rgb, tiny_config)
    expected = [(1 - m) / s for m, s in zip(tiny_config.rgb_mean, tiny_config.rgb_std, strict=True)]
    np.testing.assert_allclose(out[0, :, 0, 0].numpy(), expected, rtol=1e-6)


@pytest.mark.parametrize(
    ("size", "grid", "sub"),
    [((240, 320), (8, 10), 8), ((64, 96), (2, 3), 8), ((50, 37), (3, 4), 8), ((9, 7), (2, 2), 8)],
)
def test_patch_tokens_match_numpy_reference(size, grid, sub) -> None:
    rng = np.random.default_rng(1)
    m = rng.uniform(0, 1, size=size).astype(np.float32)
    m[0, 0] = np.nan
    expected = reliability_patch_tokens(m, grid=grid, sub=sub)
    pool = PatchTokenPool(size, grid, sub)
    got = pool(torch.from_numpy(m)[None, None])[0].numpy()
    assert got.shape == expected.shape
    # The reference sums a float32 cumulative table, which alone is off by up to ~1e-3 on a
    # 240x320 map; against exact float64 block means the torch version is within 1e-5.
    np.testing.assert_allclose(got, expected, atol=2e-3)
    np.testing.assert_allclose(got, _float64_reference(m, grid, sub), atol=1e-5)


def test_student_tokens_match_numpy_on_its_own_map(tiny_config: StudentConfig) -> None:
    model = ReliabilityStudent(tiny_config).eval()
    h, w = tiny_config.input_height, tiny_config.input_width
    with torch.no_grad():
        out = model(torch.randn(1, 3, h, w), torch.rand(1, 2, h, w))
    expected = reliability_patch_tokens(out.reliability[0, 0].numpy(), grid=tiny_config.token_grid)
    np.testing.assert_allclose(out.reliability_tokens[0].numpy(), expected, atol=2e-3)


@pytest.mark.parametrize(
    "bad",
    [
        {"input_height": 16},
        {"hidden_sizes": (32, 64, 160)},
        {"num_attention_heads": (3, 2, 5, 8)},
        {"depth_min_m": 5.0, "depth_max_m": 1.0},
        {"depth_encoding": "log"},
        {"rgb_std": (0.2, 0.0, 0.2)},
    ],
)
def test_config_rejects_bad_values(bad) -> None:
    with pytest.raises(ValueError):
        StudentConfig(**bad)


def test_config_round_trips_and_names_unknown_fields() -> None:
    config = StudentConfig(input_height=128, input_width=160)
    assert StudentConfig.from_dict(config.to_dict()) == config
    with pytest.raises(ValueError, match=r"card\.json.*bogus"):
        StudentConfig.from_dict({"bogus": 1}, source="card.json")


def test_wrong_input_size_is_rejected(tiny_config: StudentConfig) -> None:
    model = ReliabilityStudent(tiny_config)
    with pytest.raises(ValueError, match="expects inputs"):
        model(torch.zeros(1, 3, 32, 32), torch.zeros(1, 2, 32, 32))


def _float64_reference(m: np.ndarray, grid: tuple[int, int], sub: int) -> np.ndarray:
    """Exact block means with the reference's integer boundaries, in float64."""
    m = np.nan_to_num(m.astype(np.float64))
    rows, cols = grid[0] * sub, grid[1] * sub
    ys = (np.arange(rows + 1) * m.shape[0] / rows).astype(int)
    xs = (np.arange(cols + 1) * m.shape[1] / cols).astype(int)
    thumb = np.zeros((rows, cols))
    for r in range(rows):
        for c in range(cols):
            block = m[ys[r] : ys[r + 1], xs[c] : xs[c + 1]]
            thumb[r, c] = block.mean() if block.size else 0.0
    return thumb.reshape(grid[0], sub, grid[1], sub).transpose(0, 2, 1, 3).reshape(-1, sub * sub)


def test_folded_decoder_matches_the_trained_form(tiny_config: StudentConfig) -> None:
    torch.manual_seed(0)
    model = ReliabilityStudent(tiny_config)
    h, w = tiny_config.input_height, tiny_config.input_width
    with torch.no_grad():
        for _ in range(3):  # non-trivial BatchNorm statistics to fold
            model(torch.randn(2, 3, h, w), torch.rand(2, 2, h, w))
    model.eval()
    folded = model.folded()
    rgb, depth = torch.randn(2, 3, h, w), torch.rand(2, 2, h, w)
    with torch.no_grad():
        a, b = model(rgb, depth), folded(rgb, depth)
    assert float((a.reliability - b.reliability).abs().max()) < 1e-5
    assert torch.equal(a.image_tokens, b.image_tokens)
    assert sum(p.numel() for p in folded.decoder.parameters()) < sum(
        p.numel() for p in model.decoder.parameters()
    )
    with pytest.raises(RuntimeError, match="already folded"):
        folded.folded()
