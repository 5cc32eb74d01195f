"""Training and evaluation samples for the student: resizing to its input, and augmentation.

Reads any sequence of dataset samples (trustnav_schemas.dataset.DatasetSample or mappings with
the same fields: rgb, depth_stereo, teacher, material) and yields fixed-size tensors.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class AugmentConfig:
    """Photometric jitter (multiplicative factors drawn uniformly in [1 - x, 1 + x]) and flips."""

    brightness: float = 0.25
    contrast: float = 0.25
    saturation: float = 0.3
    channel_gain: float = 0.05  # per-channel white-balance drift
    hflip_p: float = 0.5

    def __post_init__(self) -> None:
        for name in ("brightness", "contrast", "saturation", "channel_gain"):
            if not 0.0 <= getattr(self, name) < 1.0:
                raise ValueError(f"augment {name} must be in [0, 1), got {getattr(self, name)}")
        if not 0.0 <= self.hflip_p <= 1.0:
            raise ValueError(f"augment hflip_p must be in [0, 1], got {self.hflip_p}")


def sample_field(sample: Any, name: str) -> np.ndarray:
    """Field ``name`` of a DatasetSample (attribute) or of a mapping with the same keys."""
    value = sample[name] if isinstance(sample, Mapping) else getattr(sample, name, None)
    if value is None:
        raise ValueError(f"sample has no field '{name}'")
    return np.asarray(value)


def resize_sample(sample: Any, size: tuple[int, int]) -> dict[str, np.ndarray]:
    """Resize one sample to size = (height, width).

    rgb and teacher are area-averaged; depth and material use nearest neighbour, so invalid depth
    stays NaN (never blended into a fake surface) and material ids stay ids."""
    rgb = sample_field(sample, "rgb")
    depth = sample_field(sample, "depth_stereo").astype(np.float32, copy=False)
    teacher = sample_field(sample, "teacher").astype(np.float32, copy=False)
    material = sample_field(sample, "material").astype(np.uint8, copy=False)
    h, w = rgb.shape[:2]
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"sample rgb must be uint8 (H, W, 3), got {rgb.dtype} {rgb.shape}")
    for name, arr in (("depth_stereo", depth), ("teacher", teacher), ("material", material)):
        if arr.shape != (h, w):
            raise ValueError(f"sample {name} has shape {arr.shape}, rgb is {(h, w)}")
    if (h, w) == tuple(size):
        return {"rgb": rgb, "depth": depth, "teacher": teacher, "material": material}
    dsize = (size[1], size[0])
    return {
        "rgb": cv2.resize(rgb, dsize, interpolation=cv2.INTER_AREA),
        "depth": cv2.resize(depth, dsize, interpolation=cv2.INTER_NEAREST),
        "teacher": cv2.resize(teacher, dsize, interpolation=cv2.INTER_AREA),
        "material": cv2.resize(material, dsize, interpolation=cv2.INTER_NEAREST),
    }


def augment(
    item: dict[str, np.ndarray], config: AugmentConfig, rng: np.random.Generator
) -> dict[str, np.ndarray]:
    """Photometric jitter on rgb only (the teacher map stays the label), then one horizontal flip
    applied to rgb, depth, teacher and material together so they stay pixel-aligned."""
    rgb = item["rgb"].astype(np.float32)
    rgb *= rng.uniform(1 - config.brightness, 1 + config.brightness)
    mean = rgb.mean()
    rgb = (rgb - mean) * rng.uniform(1 - config.contrast, 1 + config.contrast) + mean
    gray = rgb.mean(axis=2, keepdims=True)
    rgb = (rgb - gray) * rng.uniform(1 - config.saturation, 1 + config.saturation) + gray
    rgb *= rng.uniform(1 - config.channel_gain, 1 + config.channel_gain, size=3)
    out = dict(item)
    out["rgb"] = np.clip(np.rint(rgb), 0, 255).astype(np.uint8)
    if rng.random() < config.hflip_p:
        out = {k: np.ascontiguousarray(v[:, ::-1]) for k, v in out.items()}
    return out


class StudentDataset(Dataset):
    """Torch dataset of resized (and optionally augmented) samples.

    Items: rgb uint8 (h, w, 3), depth float32 (h, w) NaN invalid, teacher float32 (1, h, w),
    material uint8 (h, w). ``teacher_maps`` (index -> float32 map at the source resolution)
    replaces the stored teacher, e.g. with a VLM teacher's maps."""

    def __init__(
        self,
        samples: Sequence[Any],
        size: tuple[int, int],
        augment_config: AugmentConfig | None = None,
        teacher_maps: Mapping[int, np.ndarray] | None = None,
        seed: int = 0,
    ) -> None:
        self.samples = samples
        self.size = size
        self.augment_config = augment_config
        self.teacher_maps = teacher_maps
        self.seed = seed
        self.epoch = 0

    def __len__(self) -> int:
        return len(self.samples)

    def set_epoch(self, epoch: int) -> None:
        """Augmentation draws depend on (seed, epoch, index): reproducible and resumable."""
        self.epoch = epoch

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        sample = self.samples[index]
        if self.teacher_maps is not None:
            sample = {
                "rgb": sample_field(sample, "rgb"),
                "depth_stereo": sample_field(sample, "depth_stereo"),
                "material": sample_field(sample, "material"),
                "teacher": self.teacher_maps[index],
            }
        item = resize_sample(sample, self.size)
        if self.augment_config is not None:
            rng = np.random.default_rng((self.seed, self.epoch, index))
            item = augment(item, self.augment_config, rng)
        return {
            "rgb": torch.from_numpy(item["rgb"]),
            "depth": torch.from_numpy(item["depth"]),
            "teacher": torch.from_numpy(np.clip(item["teacher"], 0.0, 1.0))[None],
            "material": torch.from_numpy(item["material"]),
        }
