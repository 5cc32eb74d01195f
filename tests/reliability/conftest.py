"""Shared fixtures for the reliability tests: a tiny student config and synthetic samples."""

import numpy as np
import pytest

from trustnav_reliability.config import StudentConfig


@pytest.fixture
def tiny_config() -> StudentConfig:
    """A few-thousand-parameter student at 64x96 so tests run in seconds on a shared CPU."""
    return StudentConfig(
        input_height=64,
        input_width=96,
        hidden_sizes=(8, 16, 24, 32),
        num_attention_heads=(1, 1, 2, 2),
        depths=(1, 1, 1, 1),
        depth_channels=(4, 8, 8, 16),
        decoder_hidden_size=16,
        drop_path_rate=0.0,
    )


def synthetic_sample(rng: np.random.Generator, h: int = 72, w: int = 108) -> dict:
    """One sample in the dataset reader's layout: a dark diffuse scene with a bright rectangular
    'glass pane' (material 1) where depth is invalid and the teacher says unreliable (M = 0)."""
    rgb = rng.integers(20, 90, size=(h, w, 3), dtype=np.uint8)
    depth = rng.uniform(1.0, 6.0, size=(h, w)).astype(np.float32)
    material = np.zeros((h, w), dtype=np.uint8)
    teacher = np.ones((h, w), dtype=np.float32)
    y0, x0 = rng.integers(0, h // 2), rng.integers(0, w // 2)
    y1, x1 = y0 + h // 3, x0 + w // 3
    rgb[y0:y1, x0:x1] = rng.integers(180, 255, size=(y1 - y0, x1 - x0, 3), dtype=np.uint8)
    depth[y0:y1, x0:x1] = np.nan
    material[y0:y1, x0:x1] = 1
    teacher[y0:y1, x0:x1] = 0.0
    return {"rgb": rgb, "depth_stereo": depth, "teacher": teacher, "material": material}
