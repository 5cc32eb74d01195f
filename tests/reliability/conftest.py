"""Shared fixtures for the reliability tests: a tiny student config and synthetic samples."""

import numpy as np
import pytest
from testutil import write_dataset

from trustnav_reliability.config import StudentConfig


def tiny_student_config() -> StudentConfig:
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


@pytest.fixture
def tiny_config() -> StudentConfig:
    """tiny_student_config(), the student most reliability tests train or run."""
    return tiny_student_config()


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


def _tiny_clip_tokenizer():
    """A character-level CLIP tokenizer (a-z, no merges): real tokenizer code, tiny vocabulary."""
    from transformers import CLIPTokenizer

    vocab: dict[str, int] = {}
    for c in "abcdefghijklmnopqrstuvwxyz":
        vocab[c] = len(vocab)
        vocab[c + "</w>"] = len(vocab)
    vocab["<|startoftext|>"] = len(vocab)
    vocab["<|endoftext|>"] = len(vocab)
    return CLIPTokenizer(vocab=vocab, merges=[])


@pytest.fixture
def tiny_clipseg_dir(tmp_path):
    """A random 2-layer CLIPSeg with its processor, saved as a local checkpoint directory."""
    import torch
    from transformers import (
        CLIPSegConfig,
        CLIPSegForImageSegmentation,
        CLIPSegProcessor,
        ViTImageProcessor,
    )

    torch.manual_seed(0)
    tokenizer = _tiny_clip_tokenizer()
    bos, eos = tokenizer.bos_token_id, tokenizer.eos_token_id
    config = CLIPSegConfig(
        text_config={
            "vocab_size": len(tokenizer),
            "hidden_size": 16,
            "intermediate_size": 32,
            "num_hidden_layers": 2,
            "num_attention_heads": 2,
            "max_position_embeddings": 64,
            "bos_token_id": bos,
            "eos_token_id": eos,
            "pad_token_id": eos,
        },
        vision_config={
            "hidden_size": 16,
            "intermediate_size": 32,
            "num_hidden_layers": 3,
            "num_attention_heads": 2,
            "image_size": 32,
            "patch_size": 8,
        },
        projection_dim=16,
        extract_layers=(1, 2),
        reduce_dim=8,
        decoder_num_attention_heads=2,
        decoder_intermediate_size=16,
    )
    directory = tmp_path / "clipseg"
    CLIPSegForImageSegmentation(config).save_pretrained(directory)
    processor = CLIPSegProcessor(
        image_processor=ViTImageProcessor(size={"height": 32, "width": 32}), tokenizer=tokenizer
    )
    processor.save_pretrained(directory)
    return directory


@pytest.fixture
def tiny_dinov2_dir(tmp_path):
    """A random 4-layer DINOv2 (patch 8, width 24) saved as a local checkpoint directory."""
    import torch
    from transformers import Dinov2Config, Dinov2Model

    torch.manual_seed(0)
    config = Dinov2Config(
        hidden_size=24,
        num_hidden_layers=4,
        num_attention_heads=2,
        intermediate_size=48,
        patch_size=8,
        image_size=64,
    )
    directory = tmp_path / "dinov2"
    Dinov2Model(config).save_pretrained(directory)
    return directory


MATERIAL_NAMES = {0: "none", 1: "diffuse", 2: "glass", 3: "mirror", 4: "glossy", 5: "emitter"}


def full_sample(rng: np.random.Generator, scene_id: str, h: int = 72, w: int = 108) -> dict:
    """A synthetic sample with every dataset field (the non-image ones are placeholders)."""
    sample = synthetic_sample(rng, h, w)
    sample["material"] = np.where(sample["material"] == 1, 2, 1).astype(
        np.uint8
    )  # glass on diffuse
    sample.update(
        depth_true=np.nan_to_num(sample["depth_stereo"], nan=3.0),
        intrinsics=np.array([50.0, 50.0, w / 2, h / 2]),
        T_world_camera=np.eye(4),
        T_world_ego=np.eye(4),
        v0=np.zeros(3, np.float32),
        goal=np.ones(3, np.float32),
        trajectory=np.zeros((4, 3), np.float32),
        scene_id=np.array(scene_id),
    )
    return sample


def write_tiny_dataset(
    directory, scenes: dict[str, int], per_scene: int = 4, h: int = 72, w: int = 108, seed: int = 0
):
    """A real trustnav dataset on disk (schema writer): scenes maps split -> number of scenes."""
    rng = np.random.default_rng(seed)
    shards = []
    for split, count in scenes.items():
        for _ in range(count):
            scene_id = f"scene{len(shards):03d}"
            samples = [full_sample(rng, scene_id, h, w) for _ in range(per_scene)]
            shards.append((scene_id, split, samples))
    return write_dataset(
        directory,
        shards,
        resolution=(w, h),
        horizon=4,
        material_names={str(k): v for k, v in MATERIAL_NAMES.items()},
    )


@pytest.fixture
def tiny_dataset(tmp_path):
    """Three training scenes and one validation scene of four 72x108 samples each."""
    return write_tiny_dataset(tmp_path / "data", {"train": 3, "val": 1})


@pytest.fixture
def make_sample():
    """The synthetic_sample factory, for tests that need several samples."""
    return synthetic_sample
