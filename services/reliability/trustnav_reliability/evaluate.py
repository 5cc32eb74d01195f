"""Evaluation of a student checkpoint against a dataset's teacher maps, at the frames' resolution.

Metrics are defined in metrics.ReliabilityMetrics. Glare pixels come from the dataset itself: the
emitter material (light sources) or a saturated RGB channel (>= 250, the teacher's overexposure).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from trustnav_reliability.metrics import ReliabilityMetrics
from trustnav_reliability.runtime import Backend, ReliabilityPredictor

logger = logging.getLogger(__name__)

SPLIT_CHOICES = ("train", "val", "test", "all")


def heatmap_overlay(rgb: np.ndarray, reliability: np.ndarray, alpha: float = 0.5) -> np.ndarray:
    """RGB uint8 (H, W, 3) blended with M as a red (unreliable) -> green (reliable) heatmap."""
    m = np.clip(reliability, 0.0, 1.0)[..., None]
    heat = np.concatenate([1.0 - m, m, np.zeros_like(m)], axis=-1) * 255.0
    return np.clip((1 - alpha) * rgb + alpha * heat, 0, 255).astype(np.uint8)


def write_overlay(path: Path, rgb: np.ndarray, student: np.ndarray, teacher: np.ndarray) -> None:
    """PNG of [RGB | student overlay | teacher overlay] side by side."""
    panel = np.concatenate(
        [rgb, heatmap_overlay(rgb, student), heatmap_overlay(rgb, teacher)], axis=1
    )
    if not cv2.imwrite(str(path), cv2.cvtColor(panel, cv2.COLOR_RGB2BGR)):
        raise OSError(f"cannot write overlay {path}")


def evaluate(
    data: Path,
    checkpoint: Path | None = None,
    split: str = "test",
    out: Path | None = None,
    backend: Backend = "eager",
    overlays: int = 6,
    max_samples: int | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Metrics of the checkpoint (default: the shipped one) on a split of the dataset in ``data``.
    Writes ``overlays`` evenly spaced overlay PNGs to ``out`` when given."""
    from trustnav_schemas.dataset import open_dataset

    if split not in SPLIT_CHOICES:
        raise ValueError(f"split must be one of {SPLIT_CHOICES}, got {split!r}")
    dataset = open_dataset(data, None if split == "all" else split)
    if len(dataset) == 0:
        counts = {s.split: 0 for s in dataset.manifest.shards}
        for record in dataset.manifest.shards:
            counts[record.split] += record.samples
        raise ValueError(f"{data}: split {split!r} has no samples (samples per split: {counts})")
    predictor = ReliabilityPredictor.load(checkpoint, backend=backend)
    metrics = ReliabilityMetrics(dataset.manifest.material_names)
    n = len(dataset) if max_samples is None else min(len(dataset), max_samples)
    overlay_at = set(np.linspace(0, n - 1, min(overlays, n)).astype(int).tolist()) if out else set()
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    from rich.console import Console
    from rich.progress import track

    for i in track(
        range(n),
        description="evaluating",
        console=Console(stderr=True),
        disable=not progress,
    ):
        sample = dataset[i]
        m = predictor.predict(sample.rgb, sample.depth_stereo).reliability
        metrics.update(m, sample.teacher, sample.material, sample.rgb)
        if i in overlay_at:
            write_overlay(
                out / f"overlay_{i:05d}_{sample.scene_id}.png", sample.rgb, m, sample.teacher
            )
    result = metrics.result()
    logger.info(
        "evaluated %s on %d %s samples of %s: %s", predictor.model_id, n, split, data, result
    )
    return result
