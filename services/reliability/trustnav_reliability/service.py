"""The reliability service: camera/rgbd in (latest only), reliability/map out, for each namespace.

A thin zenoh adapter on ReliabilityPredictor: checks each frame, runs the student, publishes the
map at the frame's resolution with F_I and F_S as float16 tokens; status comes from the node.
"""

from __future__ import annotations

import importlib.util
import logging
import time
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field, model_validator
from pydantic_settings import SettingsConfigDict

from trustnav_bus import Node, ServiceSettings
from trustnav_reliability.runtime import Prediction, ReliabilityPredictor
from trustnav_schemas import keys
from trustnav_schemas.messages import ReliabilityMap, RgbdFrame

logger = logging.getLogger(__name__)


class ReliabilitySettings(ServiceSettings):
    """Settings of `trustnav service reliability`. Environment: TRUSTNAV_RELIABILITY_<FIELD>."""

    model_config = SettingsConfigDict(
        env_prefix="TRUSTNAV_RELIABILITY_", extra="forbid", env_nested_delimiter="__"
    )

    checkpoint: Path | None = Field(
        None, description="student checkpoint directory; default the shipped checkpoints/default"
    )
    backend: Literal["auto", "eager", "onnx"] = Field(
        "auto", description="auto: eager PyTorch on CUDA when present, else ONNX Runtime on CPU"
    )
    device: str | None = Field(None, description="torch device for the eager backend")
    input_height: int | None = Field(
        None, ge=32, description="[px] run the network at this height (default: its trained size)"
    )
    input_width: int | None = Field(None, ge=32, description="[px] and this width")
    threads: int | None = Field(None, ge=1, description="CPU threads for inference")
    min_side_px: int = Field(32, ge=1, description="[px] smaller frames are rejected")
    max_side_px: int = Field(4096, ge=32, description="[px] larger frames are rejected")
    poll_s: float = Field(0.05, gt=0, le=1.0, description="[s] wait per namespace for a frame")

    @model_validator(mode="after")
    def _both_or_neither(self) -> ReliabilitySettings:
        if (self.input_height is None) != (self.input_width is None):
            raise ValueError("set both input_height and input_width, or neither")
        if self.min_side_px > self.max_side_px:
            raise ValueError("min_side_px must not exceed max_side_px")
        return self


def frame_problem(frame: RgbdFrame, min_side: int, max_side: int) -> str | None:
    """Why a (schema-valid) frame cannot be used, or None. The codec has already checked dtypes
    and that rgb, depth and intrinsics agree; what is left is a size the network cannot serve."""
    h, w = frame.rgb.shape[:2]
    if min(h, w) < min_side or max(h, w) > max_side:
        return f"frame {frame.frame_id}: size {w}x{h} outside [{min_side}, {max_side}] px"
    return None


def to_message(
    frame: RgbdFrame,
    prediction: Prediction,
    model_id: str,
    latency_ms: float,
    stamp_ns: int | None = None,
) -> ReliabilityMap:
    """The bus form of a prediction: M quantised to uint8, tokens as float16. stamp_ns: when it
    is published (default now; the closed-loop evaluation passes its simulated time)."""
    quantised = np.rint(np.clip(prediction.reliability, 0.0, 1.0) * 255.0).astype(np.uint8)
    return ReliabilityMap(
        stamp_ns=time.time_ns() if stamp_ns is None else stamp_ns,
        camera=frame.camera,
        source_frame_id=frame.frame_id,
        source_stamp_ns=frame.stamp_ns,
        reliability=quantised,
        image_tokens=prediction.image_tokens.astype(np.float16),
        image_token_grid=prediction.image_token_grid,
        reliability_tokens=prediction.reliability_tokens.astype(np.float16),
        reliability_token_grid=prediction.reliability_token_grid,
        model_id=model_id,
        latency_ms=latency_ms,
        intrinsics=frame.intrinsics,
        T_world_camera=frame.T_world_camera,
    )


def build_predictor(settings: ReliabilitySettings) -> ReliabilityPredictor:
    """The predictor the settings ask for; backend auto picks CUDA eager or CPU ONNX Runtime."""
    import torch

    backend = settings.backend
    if backend == "auto":
        backend = "eager" if torch.cuda.is_available() else "onnx"
        if backend == "onnx" and importlib.util.find_spec("onnxruntime") is None:
            logger.warning("onnxruntime is not installed: running eager PyTorch on CPU (slower)")
            backend = "eager"
    size = (
        (settings.input_height, settings.input_width)
        if settings.input_height is not None and settings.input_width is not None
        else None
    )
    return ReliabilityPredictor.load(
        settings.checkpoint, backend, settings.device, size, settings.threads
    )


class ReliabilityService:
    """One node serving every namespace in its settings, round-robin, newest frame only."""

    def __init__(self, node: Node, settings: ReliabilitySettings, predictor: ReliabilityPredictor):
        self.node = node
        self.settings = settings
        self.predictor = predictor
        self.frames = {ns: node.subscribe_latest(keys.CAMERA_RGBD.at(ns)) for ns in node.namespaces}
        self.publishers = {
            ns: node.publisher(keys.RELIABILITY_MAP.at(ns)) for ns in node.namespaces
        }
        node.stats.note("model", predictor.model_id)
        node.stats.note("backend", f"{predictor.backend} on {predictor.device}")
        node.stats.note("input_size", f"{predictor.size[1]}x{predictor.size[0]}")

    def step(self, namespace: str) -> bool:
        """Serve the newest frame of one namespace, if any. True when a map was published."""
        frame = self.frames[namespace].get(timeout=self.settings.poll_s)
        if frame is None:
            return False
        received = time.perf_counter()
        problem = frame_problem(frame, self.settings.min_side_px, self.settings.max_side_px)
        if problem:
            self.node.report_error(f"{namespace}/frame", problem)
            return False
        try:
            prediction = self.predictor.predict(frame.rgb, frame.depth_m())
        except ValueError as error:
            self.node.report_error(f"{namespace}/frame", f"frame {frame.frame_id}: {error}")
            return False
        infer_ms = (time.perf_counter() - received) * 1e3
        message = to_message(frame, prediction, self.predictor.model_id, infer_ms)
        self.publishers[namespace].put(message)
        latency_ms = (time.perf_counter() - received) * 1e3
        self.node.stats.latency("infer_ms").observe(infer_ms)
        self.node.stats.latency("latency_ms").observe(latency_ms)
        self.node.stats.count("maps_published")
        return True

    def run(self) -> None:
        while self.node.running:
            for namespace in self.frames:
                self.step(namespace)


def run(settings: ReliabilitySettings) -> None:
    """Load the student, warm it up, then serve until SIGINT/SIGTERM."""
    predictor = build_predictor(settings)
    # One warm-up frame: the first real frame should not pay for lazy initialisation.
    h, w = predictor.size
    predictor.predict(np.zeros((h, w, 3), np.uint8), np.ones((h, w), np.float32))
    logger.info(
        "reliability model %s (%s on %s) at %dx%d",
        predictor.model_id,
        predictor.backend,
        predictor.device,
        w,
        h,
    )
    with Node("reliability", settings.bus) as node:
        ReliabilityService(node, settings, predictor).run()
