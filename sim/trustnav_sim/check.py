"""`sim check`: does the simulated D455 fail like a real one? Renders views aimed at hazards and
compares stereo depth with the truth, per material.

Pure measurement: scenes in, one JSON-ready dict out, including the issue's acceptance tests."""

import logging
import math
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from trustnav_schemas.geometry import optical_pose
from trustnav_sim.camera import CameraModel
from trustnav_sim.materials import MATERIAL_IDS, Material
from trustnav_sim.render import Renderer
from trustnav_sim.scene import Scene
from trustnav_sim.stereo import StereoConfig
from trustnav_sim.truth import TrueDistanceField

logger = logging.getLogger(__name__)

HAZARDS = (Material.GLASS, Material.MIRROR, Material.EMITTER, Material.GLOSSY)
#: Acceptance thresholds of issue 3.
FOOLED_MIN_ERROR_M = 0.5
BACKGROUND_BEHIND_M = 1.0
GLARE_MIN_INVALID = 0.5
DIFFUSE_MAX_REL_ERROR = 0.05
GLARE_SATURATION = 0.5


def choose_views(
    scene: Scene,
    field_: TrueDistanceField,
    n_views: int,
    rng: np.random.Generator,
    clearance_m: float = 0.5,
) -> list[np.ndarray]:
    """Up to ``n_views`` camera poses T_world_camera in free space (>= clearance_m from any
    geometry), each 1.5-6 m from a target it looks at: hazards first, in turn, then any box."""
    lo, hi = scene.bounds_array
    targets = [b for m in HAZARDS for b in scene.boxes if b.material is m]
    rng.shuffle(targets)
    by_material = {m: [b for b in targets if b.material is m] for m in HAZARDS}
    ordered = [
        b for group in zip(*[v for v in by_material.values() if v], strict=False) for b in group
    ]
    ordered += [b for b in targets if b not in ordered] + list(scene.boxes)
    poses: list[np.ndarray] = []
    for box in ordered:
        if len(poses) >= n_views:
            break
        aim = np.asarray(box.center, dtype=np.float64)
        if box.material is Material.GLOSSY:
            aim = aim + rng.uniform(-0.3, 0.3, 3) * np.asarray(box.size)
        for _ in range(40):
            dist, bearing = rng.uniform(1.5, 6.0), rng.uniform(-math.pi, math.pi)
            pos = aim + dist * np.array([math.cos(bearing), math.sin(bearing), 0.0])
            pos[2] = rng.uniform(0.8, min(2.2, hi[2] - 0.6))
            if np.any(pos <= lo + clearance_m) or np.any(pos >= hi - clearance_m):
                continue
            if field_.distance(pos[None])[0] < clearance_m:
                continue
            delta = aim - pos
            yaw = math.atan2(delta[1], delta[0])
            pitch = float(np.clip(math.atan2(delta[2], math.hypot(delta[0], delta[1])), -0.6, 0.6))
            poses.append(optical_pose(pos, yaw, pitch))
            break
    return poses


@dataclass
class _Samples:
    """Per-pixel samples gathered over views for one set of scenes."""

    error: dict[str, list[np.ndarray]] = field(default_factory=dict)  # stereo - true, NaN invalid
    true: dict[str, list[np.ndarray]] = field(default_factory=dict)
    behind: dict[str, list[np.ndarray]] = field(default_factory=dict)  # background - true
    glare_invalid: list[np.ndarray] = field(default_factory=list)
    n_scenes: int = 0
    n_views: int = 0

    def add(self, name: str, error: np.ndarray, true: np.ndarray, behind: np.ndarray) -> None:
        self.error.setdefault(name, []).append(error)
        self.true.setdefault(name, []).append(true)
        self.behind.setdefault(name, []).append(behind)


def _median(x: np.ndarray) -> float | None:
    return float(np.median(x)) if len(x) else None


def _summary(s: _Samples) -> dict:
    materials = {}
    for m in (Material.DIFFUSE, *HAZARDS):
        name = str(m)
        if name not in s.error:
            materials[name] = {"n_pixels": 0, "invalid_fraction": None, "median_error_m": None}
            continue
        err = np.concatenate(s.error[name])
        behind = np.concatenate(s.behind[name])
        valid = np.isfinite(err)
        entry = {
            "n_pixels": len(err),
            "invalid_fraction": float(1.0 - valid.mean()) if len(err) else None,
            "median_error_m": _median(err[valid]),
        }
        if m in (Material.GLASS, Material.MIRROR):
            far = np.nan_to_num(behind, nan=-1.0) > BACKGROUND_BEHIND_M
            entry["n_pixels_background_gt1m"] = int(far.sum())
            entry["invalid_fraction_background_gt1m"] = (
                float(1.0 - valid[far].mean()) if far.any() else None
            )
            entry["median_error_background_gt1m"] = _median(err[far & valid])
            entry["median_background_behind_m"] = _median(behind[far])
        materials[name] = entry
    diffuse_rel = None
    if str(Material.DIFFUSE) in s.error:
        err = np.concatenate(s.error[str(Material.DIFFUSE)])
        true = np.concatenate(s.true[str(Material.DIFFUSE)])
        ok = np.isfinite(err)
        diffuse_rel = _median(np.abs(err[ok]) / true[ok])
    glare = np.concatenate(s.glare_invalid) if s.glare_invalid else np.zeros(0, bool)
    summary = {
        "n_scenes": s.n_scenes,
        "n_views": s.n_views,
        "materials": materials,
        "diffuse_median_rel_error": diffuse_rel,
        "glare_invalid_fraction": float(glare.mean()) if len(glare) else None,
        "n_glare_pixels": len(glare),
    }
    summary["acceptance"] = _acceptance(summary)
    return summary


def _acceptance(summary: dict) -> dict:
    def exceeds(value: float | None, bound: float) -> bool:
        return value is not None and value > bound

    glass = summary["materials"]["glass"].get("median_error_background_gt1m")
    mirror = summary["materials"]["mirror"].get("median_error_background_gt1m")
    glare = summary["glare_invalid_fraction"]
    diffuse = summary["diffuse_median_rel_error"]
    result = {
        "glass_fooled_gt_0.5m": exceeds(glass, FOOLED_MIN_ERROR_M),
        "mirror_fooled_gt_0.5m": exceeds(mirror, FOOLED_MIN_ERROR_M),
        "glare_half_invalid": glare is not None and glare >= GLARE_MIN_INVALID,
        "diffuse_rel_error_le_5pct": diffuse is not None and diffuse <= DIFFUSE_MAX_REL_ERROR,
    }
    result["passed"] = all(result.values())
    return result


def measure_view(renderer: Renderer, T_world_camera: np.ndarray, samples: _Samples) -> None:
    """Render one view and add its per-material samples (the left band that never has stereo
    depth, and pixels without a true surface, are left out)."""
    obs = renderer.observe(T_world_camera)
    behind = renderer.background_depth(T_world_camera) - obs.depth_true
    band = renderer.stereo_config.num_disparities // renderer.stereo_config.scale
    keep = np.isfinite(obs.depth_true)
    keep[:, :band] = False
    error = obs.depth_stereo - obs.depth_true
    for m in (Material.DIFFUSE, *HAZARDS):
        mask = keep & (obs.material == MATERIAL_IDS[m])
        if mask.any():
            samples.add(str(m), error[mask], obs.depth_true[mask], behind[mask])
    glare = keep & (
        (obs.material == MATERIAL_IDS[Material.EMITTER]) | (obs.saturation >= GLARE_SATURATION)
    )
    samples.glare_invalid.append(~np.isfinite(obs.depth_stereo[glare]))
    samples.n_views += 1


def run_check(
    sets: dict[str, Iterable[Scene]],
    views_per_scene: int = 8,
    seed: int = 0,
    camera: CameraModel | None = None,
    stereo: StereoConfig | None = None,
    progress=None,
) -> dict:
    """Measure every named set of scenes. Returns {"sets": {name: summary}, "all": summary};
    ``progress`` is called with a short text after each scene."""
    rng = np.random.default_rng(seed)
    per_set: dict[str, _Samples] = {}
    total = _Samples()
    for set_name, scenes in sets.items():
        samples = per_set.setdefault(set_name, _Samples())
        for scene in scenes:
            renderer = Renderer(scene, camera, stereo)
            poses = choose_views(scene, TrueDistanceField(scene), views_per_scene, rng)
            if not poses:
                logger.warning("scene %s: no free camera position found, skipped", scene.name)
                continue
            for T in poses:
                measure_view(renderer, T, samples)
            samples.n_scenes += 1
            if progress is not None:
                progress(f"{set_name}: {scene.name} ({len(poses)} views)")
        for key in ("error", "true", "behind"):
            for name, values in getattr(samples, key).items():
                getattr(total, key).setdefault(name, []).extend(values)
        total.glare_invalid.extend(samples.glare_invalid)
        total.n_scenes += samples.n_scenes
        total.n_views += samples.n_views
    result = _summary(total)
    result["sets"] = {name: _summary(s) for name, s in per_set.items()}
    passed = all(s["acceptance"]["passed"] for s in result["sets"].values()) and bool(per_set)
    result["passed"] = passed
    return result
