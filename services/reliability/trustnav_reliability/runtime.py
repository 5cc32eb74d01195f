"""Inference for one frame at a time: eager PyTorch (the reference) or ONNX Runtime (fast on CPU).

Frames of any size are resized to the network's input, the map comes back at the frame's size;
normalisation and depth encoding are part of the exported graph, so both backends see the same.
"""

from __future__ import annotations

import logging
import os
import tempfile
import time
import warnings
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
import torch
from torch import nn

from trustnav_reliability.checkpoint import DEFAULT_CHECKPOINT, load_student
from trustnav_reliability.config import StudentConfig
from trustnav_reliability.model import ReliabilityStudent, encode_depth, normalize_rgb

logger = logging.getLogger(__name__)

Backend = Literal["eager", "onnx"]
_OUTPUTS = ("reliability", "image_tokens", "reliability_tokens")


@dataclass
class Prediction:
    """reliability: float32 (H, W) in [0, 1] at the frame's resolution. image_tokens: F_I float32
    (N_I, C_I) over image_token_grid; reliability_tokens: F_S float32 (N_I, sub*sub), same grid."""

    reliability: np.ndarray
    image_tokens: np.ndarray
    image_token_grid: tuple[int, int]
    reliability_tokens: np.ndarray
    reliability_token_grid: tuple[int, int]


class _Graph(nn.Module):
    """The exported graph: raw inputs (uint8 RGB (1, h, w, 3), depth metres (1, h, w) with NaN)
    -> (map (1, 1, h, w), F_I (1, N, C), F_S (1, N, sub*sub))."""

    def __init__(self, student: ReliabilityStudent) -> None:
        super().__init__()
        self.student = student

    def forward(
        self, rgb: torch.Tensor, depth: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        cfg = self.student.config
        out = self.student(normalize_rgb(rgb, cfg), encode_depth(depth, cfg))
        return out.reliability, out.image_tokens, out.reliability_tokens


def with_input_size(student: ReliabilityStudent, size: tuple[int, int]) -> ReliabilityStudent:
    """The same weights run at another input resolution (the MiT has no position embeddings;
    only the F_S pooling and the token grid depend on the size)."""
    if size == (student.config.input_height, student.config.input_width):
        return student
    config: StudentConfig = replace(student.config, input_height=size[0], input_width=size[1])
    resized = ReliabilityStudent(config)
    resized.load_state_dict(student.state_dict())
    return resized.to(next(student.parameters()).device).eval()


def export_onnx(student: ReliabilityStudent, path: Path) -> Path:
    """Export the student (with its input normalisation) to ONNX at its configured input size."""
    cfg = student.config
    graph = _Graph(student.cpu().eval()).eval()
    rgb = torch.zeros(1, cfg.input_height, cfg.input_width, 3, dtype=torch.uint8)
    depth = torch.ones(1, cfg.input_height, cfg.input_width)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
    # The tracer warns that shape checks become constants: intended, the graph is per size.
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(
            graph,
            (rgb, depth),
            str(tmp),
            input_names=["rgb", "depth"],
            output_names=list(_OUTPUTS),
            opset_version=17,
            dynamo=False,
        )
    os.replace(tmp, path)
    return path


def _cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "trustnav" / "reliability"


class ReliabilityPredictor:
    """Runs the student on single frames.

    backend "eager": PyTorch on ``device`` (CUDA when present by default). backend "onnx": ONNX
    Runtime on CPU (or its CUDA provider when installed), the graph exported once per model id and
    input size into the user cache. ``input_size`` (h, w) overrides the resolution the network runs
    at (lower is faster; the token grid follows it). ``fold`` runs the decoder in its folded,
    mathematically equivalent inference form (AllMlpDecoder.folded)."""

    def __init__(
        self,
        student: ReliabilityStudent,
        model_id: str,
        backend: Backend = "eager",
        device: str | None = None,
        input_size: tuple[int, int] | None = None,
        threads: int | None = None,
        onnx_path: Path | None = None,
        fold: bool = True,
    ) -> None:
        if backend not in ("eager", "onnx"):
            raise ValueError(f"backend must be 'eager' or 'onnx', got {backend!r}")
        self.model_id = model_id
        self.backend = backend
        size = input_size or (student.config.input_height, student.config.input_width)
        resized = with_input_size(student.eval(), size)
        self.student = resized.folded() if fold else resized
        self.config = self.student.config
        self.size = size
        if threads is not None:
            torch.set_num_threads(threads)
        if backend == "eager":
            self.device = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
            self.graph = _Graph(self.student.to(self.device)).eval()
            self.session = None
        else:
            import onnxruntime as ort

            self.device = torch.device("cpu")
            variant = "folded" if fold else "plain"
            path = onnx_path or _cache_dir() / f"{model_id}_{size[0]}x{size[1]}_{variant}.onnx"
            if not path.is_file():
                t0 = time.monotonic()
                try:
                    export_onnx(self.student, path)
                except OSError as error:
                    # A read-only home (containers): export for this process only.
                    path = Path(tempfile.mkdtemp(prefix="trustnav-reliability-")) / path.name
                    logger.warning("cannot write the ONNX cache (%s); using %s", error, path)
                    export_onnx(self.student, path)
                logger.info("exported %s in %.1f s", path, time.monotonic() - t0)
            options = ort.SessionOptions()
            options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
            if threads is not None:
                options.intra_op_num_threads = threads
            providers = [
                p
                for p in ("CUDAExecutionProvider", "CPUExecutionProvider")
                if p in ort.get_available_providers()
            ]
            self.session = ort.InferenceSession(str(path), options, providers=providers)
            self.graph = None

    @classmethod
    def load(
        cls,
        checkpoint: str | Path | None = None,
        backend: Backend = "eager",
        device: str | None = None,
        input_size: tuple[int, int] | None = None,
        threads: int | None = None,
    ) -> ReliabilityPredictor:
        """From a checkpoint directory (default: the shipped one)."""
        student, card = load_student(checkpoint or DEFAULT_CHECKPOINT)
        return cls(student, card["model_id"], backend, device, input_size, threads)

    @property
    def token_grid(self) -> tuple[int, int]:
        return self.config.token_grid

    def run_network(self, rgb: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, ...]:
        """rgb uint8 (h, w, 3), depth float32 (h, w) at the network's input size ->
        (map (h, w), F_I (N, C), F_S (N, sub*sub)), float32."""
        if self.session is not None:
            outs = self.session.run(None, {"rgb": rgb[None], "depth": depth[None]})
        else:
            with torch.inference_mode():
                r = torch.from_numpy(rgb[None]).to(self.device)
                d = torch.from_numpy(depth[None]).to(self.device)
                outs = [o.float().cpu().numpy() for o in self.graph(r, d)]
        return outs[0][0, 0], outs[1][0], outs[2][0]

    def predict(self, rgb: np.ndarray, depth: np.ndarray) -> Prediction:
        """rgb uint8 (H, W, 3); depth float32 (H, W) metres, NaN invalid. Any H, W."""
        if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
            raise ValueError(f"rgb must be uint8 (H, W, 3), got {rgb.dtype} {rgb.shape}")
        if depth.shape != rgb.shape[:2]:
            raise ValueError(f"depth shape {depth.shape} does not match rgb {rgb.shape[:2]}")
        h, w = rgb.shape[:2]
        net_h, net_w = self.size
        depth = depth.astype(np.float32, copy=False)
        if (h, w) != (net_h, net_w):
            small_rgb = cv2.resize(rgb, (net_w, net_h), interpolation=cv2.INTER_AREA)
            small_depth = cv2.resize(depth, (net_w, net_h), interpolation=cv2.INTER_NEAREST)
        else:
            small_rgb, small_depth = rgb, depth
        m, f_i, f_s = self.run_network(
            np.ascontiguousarray(small_rgb), np.ascontiguousarray(small_depth)
        )
        if (h, w) != (net_h, net_w):
            m = cv2.resize(m, (w, h), interpolation=cv2.INTER_LINEAR)
        grid = self.token_grid
        return Prediction(np.clip(m, 0.0, 1.0), f_i, grid, f_s, grid)
