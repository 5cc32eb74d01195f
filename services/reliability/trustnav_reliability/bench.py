"""Speed of the student against its teachers on this machine (milliseconds per frame, peak memory).

The teachers are built from their real configurations with random weights (CLIPSeg ViT-B/16 at
352x352 with four prompts, DINOv2-B/14): their cost does not depend on the weights' values.
"""

from __future__ import annotations

import logging
import resource
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from trustnav_reliability.checkpoint import CARD_FILE, DEFAULT_CHECKPOINT, load_student
from trustnav_reliability.config import StudentConfig
from trustnav_reliability.model import ReliabilityStudent
from trustnav_reliability.runtime import Backend, ReliabilityPredictor
from trustnav_reliability.teachers import CONCEPT_PROMPTS

logger = logging.getLogger(__name__)

STUDENT_SIZES = ((240, 320), (480, 640))


def time_ms(fn: Callable[[], Any], repeats: int, warmup: int) -> float:
    """Median wall time of fn() in milliseconds after ``warmup`` untimed calls."""
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        samples.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(samples)


def _frame(h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8)
    depth = rng.uniform(0.3, 8.0, size=(h, w)).astype(np.float32)
    depth[:, : w // 10] = np.nan  # the stereo camera's blind left band
    return rgb, depth


def _student(checkpoint: Path | None) -> tuple[ReliabilityStudent, str]:
    path = checkpoint or DEFAULT_CHECKPOINT
    if (path / CARD_FILE).is_file():
        student, card = load_student(path)
        return student, card["model_id"]
    logger.warning("no checkpoint at %s: timing a randomly initialised MiT-B0 student", path)
    return ReliabilityStudent(StudentConfig()).eval(), "random-mitb0"


def student_ms(
    student: ReliabilityStudent,
    model_id: str,
    size: tuple[int, int],
    backend: Backend,
    repeats: int,
    warmup: int,
    threads: int | None = None,
    native: bool = False,
) -> float:
    """Per-frame time of the full predict() of a frame of ``size`` (resize, network, upsampling),
    the network run at the checkpoint's input resolution as the service and `trustnav eval
    reliability` run it, or at the frame's own resolution (native)."""
    predictor = ReliabilityPredictor(
        student,
        model_id,
        backend=backend,
        device="cpu",
        input_size=size if native else None,
        threads=threads,
    )
    rgb, depth = _frame(*size)
    return time_ms(lambda: predictor.predict(rgb, depth), repeats, warmup)


def clipseg_ms(repeats: int, warmup: int) -> float:
    """CLIPSeg (ViT-B/16, 352x352, rd64 decoder) scoring one image against the four prompts."""
    from transformers import CLIPSegConfig, CLIPSegForImageSegmentation

    config = CLIPSegConfig(vision_config={"patch_size": 16, "image_size": 352}, reduce_dim=64)
    model = CLIPSegForImageSegmentation(config).eval()
    n = len(CONCEPT_PROMPTS)
    input_ids = torch.randint(1, config.text_config.vocab_size - 2, (n, 12))
    input_ids[:, -1] = config.text_config.eos_token_id
    pixel_values = torch.randn(n, 3, 352, 352)

    def run() -> None:
        with torch.inference_mode():
            torch.sigmoid(model(input_ids=input_ids, pixel_values=pixel_values).logits)

    return time_ms(run, repeats, warmup)


def dinov2_ms(size: tuple[int, int], repeats: int, warmup: int) -> float:
    """DINOv2-B/14 with all hidden states, at the patch multiple nearest ``size``."""
    from transformers import Dinov2Config, Dinov2Model

    config = Dinov2Config()  # ViT-B/14: 768 wide, 12 layers
    model = Dinov2Model(config).eval()
    p = config.patch_size
    h, w = round(size[0] / p) * p, round(size[1] / p) * p
    x = torch.randn(1, 3, h, w)

    def run() -> None:
        with torch.inference_mode():
            model(pixel_values=x, output_hidden_states=True)

    return time_ms(run, repeats, warmup)


def peak_rss_mb() -> float:
    """Peak resident memory of this process [MiB] (Linux reports ru_maxrss in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def run_bench(
    checkpoint: Path | None = None,
    backend: Backend = "onnx",
    repeats: int = 20,
    warmup: int = 3,
    teacher_repeats: int = 3,
    threads: int | None = None,
) -> dict[str, Any]:
    """The `trustnav bench reliability --json` object. student_ms: frames of each size through the
    shipped pipeline (network at the checkpoint's input resolution, network_input, whose quality
    `trustnav eval reliability` measures); student_ms_native: the network run at the frame's own
    resolution instead. peak_rss_mb is this process's peak resident memory while only the
    student ran, before the teachers are built."""
    if threads is not None:
        torch.set_num_threads(threads)
    student, model_id = _student(checkpoint)
    times, native = {}, {}
    for h, w in STUDENT_SIZES:
        for out, at_frame in ((times, False), (native, True)):
            out[f"{h}x{w}"] = round(
                student_ms(student, model_id, (h, w), backend, repeats, warmup, threads, at_frame),
                2,
            )
    # The student's footprint: peak RSS before the (much larger) teachers are built.
    student_rss = peak_rss_mb()
    vlm = clipseg_ms(teacher_repeats, 1)
    feat = dinov2_ms(STUDENT_SIZES[0], teacher_repeats, 1)
    return {
        "student_ms": times,
        "network_input": f"{student.config.input_height}x{student.config.input_width}",
        "student_ms_native": native,
        "teacher_vlm_ms": round(vlm, 2),
        "teacher_feat_ms": round(feat, 2),
        "ratio_vlm": round(vlm / times["240x320"], 2),
        "peak_rss_mb": round(student_rss, 1),
    }


def compare_variants(
    checkpoint: Path | None, repeats: int, warmup: int, threads: int | None = None
) -> dict[str, float]:
    """Student at 240x320 under each speed-up tried, timed interleaved (round-robin) so that load
    from other processes hits every variant alike: eager PyTorch (the reference), channels-last,
    the folded decoder, ONNX Runtime, and ONNX Runtime at lower internal resolutions (the frame
    stays 240x320). Median milliseconds per frame."""
    student, model_id = _student(checkpoint)
    rgb, depth = _frame(240, 320)
    variants = {
        "eager": ReliabilityPredictor(student, model_id, "eager", "cpu", None, threads, fold=False),
        "eager-folded": ReliabilityPredictor(student, model_id, "eager", "cpu", None, threads),
        "onnx": ReliabilityPredictor(student, model_id, "onnx", None, None, threads, fold=False),
        "onnx-folded": ReliabilityPredictor(student, model_id, "onnx", None, None, threads),
        "onnx-folded@192x256": ReliabilityPredictor(
            student, model_id, "onnx", None, (192, 256), threads
        ),
        "onnx-folded@160x224": ReliabilityPredictor(
            student, model_id, "onnx", None, (160, 224), threads
        ),
    }
    channels_last = ReliabilityPredictor(
        student, model_id, "eager", "cpu", None, threads, fold=False
    )
    channels_last.graph = channels_last.graph.to(memory_format=torch.channels_last)
    variants["eager-channels-last"] = channels_last
    samples: dict[str, list[float]] = {name: [] for name in variants}
    for _ in range(warmup):
        for predictor in variants.values():
            predictor.predict(rgb, depth)
    for _ in range(repeats):
        for name, predictor in variants.items():
            t0 = time.perf_counter()
            predictor.predict(rgb, depth)
            samples[name].append((time.perf_counter() - t0) * 1e3)
    return {name: round(statistics.median(v), 2) for name, v in samples.items()}
