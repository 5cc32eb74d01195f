"""`trustnav eval mapping`: the fused ESDF against the scene's true signed distance, and how much of
the glass in view the hard layer covers, with the reliability layers and with depth only.

Each scene's frames are fused in order into two fresh maps (reliability-aware and depth-only);
after every frame the local grid around that camera is scored against the simulator's true
distances (trustnav_sim, imported when a dataset is read). The mapping service never needs the
simulator; this harness module composes the two.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from trustnav_mapping.config import MappingConfig
from trustnav_mapping.core import MappingCore
from trustnav_mapping.esdf import LocalEsdf
from trustnav_mapping.projection import world_rays

log = logging.getLogger(__name__)

#: a glass cell counts as detected when a hard obstacle lies within this distance [m]
GLASS_DETECTION_RADIUS_M = 0.3

SignedDistance = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class EvalFrame:
    """One frame to fuse and score. Images (H, W): depth (the sensor's, NaN invalid) [m];
    reliability (the map input, None = depth only) and teacher (the reference M that defines
    "reliable" for scoring) in [0, 1]; glass bool; depth_true [m] with glass as a surface."""

    scene_id: str
    depth: np.ndarray
    reliability: np.ndarray | None
    teacher: np.ndarray
    glass: np.ndarray
    depth_true: np.ndarray
    intrinsics: tuple[float, float, float, float]
    T_world_camera: np.ndarray


def reliable_view_voxels(
    esdf: LocalEsdf, frame: EvalFrame, config: MappingConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Voxels of the local grid seen through valid, reliable pixels of this frame: observed, in
    front of (or at) the measured surface, whose centre projects onto a pixel with valid depth
    and teacher M > tau_soft. Returns (index (N, 3) int, centre (N, 3) [m])."""
    index = np.argwhere(esdf.observed)
    centre = esdf.origin + index * esdf.resolution_m
    T = frame.T_world_camera
    cam = (centre - T[:3, 3]) @ T[:3, :3]
    z = cam[:, 2]
    fx, fy, cx, cy = frame.intrinsics
    h, w = frame.depth.shape
    in_range = (z >= config.near_m) & (z <= config.far_m)
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.rint(fx * cam[:, 0] / z + cx)
        v = np.rint(fy * cam[:, 1] / z + cy)
    keep = in_range & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    index, centre, z = index[keep], centre[keep], z[keep]
    pixel = v[keep].astype(np.int64) * w + u[keep].astype(np.int64)
    d = frame.depth.reshape(-1)[pixel]
    m = frame.teacher.reshape(-1)[pixel]
    with np.errstate(invalid="ignore"):
        seen = np.isfinite(d) & (m > config.tau_soft) & (z <= d + esdf.resolution_m / 2)
    return index[seen], centre[seen]


def glass_cells(esdf: LocalEsdf, frame: EvalFrame, config: MappingConfig) -> np.ndarray:
    """int (N, 3) local-grid indices of the voxels holding the glass surface in view (pixels
    labelled glass, back-projected with the true depth within near_m..far_m), each voxel once."""
    d = frame.depth_true
    with np.errstate(invalid="ignore"):
        sel = frame.glass & np.isfinite(d) & (d >= config.near_m) & (d <= config.far_m)
    rays = world_rays(frame.intrinsics, d.shape, frame.T_world_camera[:3, :3])
    points = frame.T_world_camera[:3, 3] + rays[sel] * d[sel][:, None]
    index = np.unique(np.rint((points - esdf.origin) / esdf.resolution_m).astype(np.int64), axis=0)
    inside = np.all((index >= 0) & (index < np.array(esdf.hard.shape)), axis=1)
    return index[inside]


def evaluate_frames(
    frames: Iterable[EvalFrame],
    truth: Callable[[str], SignedDistance],
    config: MappingConfig | None = None,
) -> dict:
    """Fuse each scene's frames (in order) with and without reliability and score every frame.

    truth(scene_id) gives that scene's true signed distance function (float (N, 3) -> (N,) [m]).
    Returns {"esdf_median_abs_error_m", "esdf_median_abs_error_m_depth_only", "voxel_m",
    "glass_detection": {"with_reliability", "depth_only"}, "n_frames", "glass_cells",
    "error_voxels"}; a metric with nothing to measure is None. The error is scored on the
    reliability-aware hard layer, whose virtual obstacles (not in the true geometry) pull distances
    down near unreliable regions; the depth-only figure scores the same voxels without them."""
    config = config or MappingConfig()
    errors: list[np.ndarray] = []
    errors_depth_only: list[np.ndarray] = []
    detected = {"with_reliability": 0, "depth_only": 0}
    n_glass = n_frames = 0
    scene = None
    for i, frame in enumerate(frames):
        if frame.scene_id != scene:
            scene = frame.scene_id
            sdf = truth(scene)
            maps = {"with_reliability": MappingCore(config), "depth_only": MappingCore(config)}
        stamp = i * 100_000_000
        esdfs = {
            "with_reliability": maps["with_reliability"].update(
                frame.depth, frame.intrinsics, frame.T_world_camera, frame.reliability, stamp
            ),
            "depth_only": maps["depth_only"].update(
                frame.depth, frame.intrinsics, frame.T_world_camera, None, stamp
            ),
        }
        esdf = esdfs["with_reliability"]
        index, centre = reliable_view_voxels(esdf, frame, config)
        if len(index):
            true = np.clip(sdf(centre), -config.truncation_m, config.truncation_m)
            errors.append(np.abs(esdf.hard[tuple(index.T)] - true))
            errors_depth_only.append(np.abs(esdfs["depth_only"].hard[tuple(index.T)] - true))
        cells = glass_cells(esdf, frame, config)
        n_glass += len(cells)
        for name, layer in esdfs.items():
            detected[name] += int(np.sum(layer.hard[tuple(cells.T)] <= GLASS_DETECTION_RADIUS_M))
        n_frames += 1

    def median(chunks: list[np.ndarray]) -> float | None:
        return float(np.median(np.concatenate(chunks))) if chunks else None

    return {
        "esdf_median_abs_error_m": median(errors),
        # The same voxels in the depth-only map: the geometry alone, without virtual obstacles.
        "esdf_median_abs_error_m_depth_only": median(errors_depth_only),
        "voxel_m": config.resolution_m,
        "glass_detection": {
            name: (count / n_glass if n_glass else None) for name, count in detected.items()
        },
        "n_frames": n_frames,
        "glass_cells": n_glass,
        "error_voxels": int(sum(len(e) for e in errors)),
    }


def dataset_frames(
    data: Path,
    split: str,
    reliability_ckpt: Path | None = None,
    max_frames: int | None = None,
) -> tuple[Iterator[EvalFrame], Callable[[str], SignedDistance], int]:
    """(frames, truth, n) for a trustnav dataset split; the reliability input is the stored
    teacher map, or the student of ``reliability_ckpt`` run on each frame."""
    from trustnav_schemas.dataset import open_dataset
    from trustnav_sim.scene import load_scene
    from trustnav_sim.truth import TrueDistanceField

    dataset = open_dataset(data, split)
    if len(dataset) == 0:
        raise ValueError(f"{data}: split {split!r} holds no samples")
    names = dataset.manifest.material_names
    glass_ids = [i for i, name in names.items() if name == "glass"]
    if not glass_ids:
        raise ValueError(f"{data}/manifest.json: material_names has no 'glass' ({names})")
    predictor = None
    if reliability_ckpt is not None:
        from trustnav_reliability.runtime import ReliabilityPredictor

        predictor = ReliabilityPredictor.load(reliability_ckpt, backend="eager", device="cpu")

    def truth(scene_id: str) -> SignedDistance:
        return TrueDistanceField(load_scene(dataset.scene_file(scene_id))).distance

    def frames() -> Iterator[EvalFrame]:
        for i, sample in enumerate(dataset):
            if max_frames is not None and i >= max_frames:
                return
            reliability = sample.teacher
            if predictor is not None:
                reliability = predictor.predict(sample.rgb, sample.depth_stereo).reliability
            yield EvalFrame(
                scene_id=sample.scene_id,
                depth=sample.depth_stereo,
                reliability=reliability,
                teacher=sample.teacher,
                glass=np.isin(sample.material, glass_ids),
                depth_true=sample.depth_true,
                intrinsics=tuple(float(v) for v in sample.intrinsics),
                T_world_camera=sample.T_world_camera,
            )

    n = len(dataset) if max_frames is None else min(len(dataset), max_frames)
    return frames(), truth, n


def run_evaluation(
    data: Path, split: str, reliability_ckpt: Path | None = None, max_frames: int | None = None
) -> dict:
    """The `trustnav eval mapping` result for a dataset split (see evaluate_frames)."""
    from rich.console import Console
    from rich.progress import track

    frames, truth, n = dataset_frames(data, split, reliability_ckpt, max_frames)
    progress = track(frames, total=n, description="mapping eval", console=Console(stderr=True))
    result = evaluate_frames(progress, truth)
    result["reliability_input"] = str(reliability_ckpt) if reliability_ckpt else "teacher"
    result["split"] = split
    return result
