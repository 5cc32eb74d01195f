"""Offline evaluation `trustnav eval planner`: our planner, its ablations and baselines on held-out
scenes, from the inputs a real system has, scored against the TRUE scene geometry.

Per test sample: stereo depth -> the reliability student (map, F_I, F_S) -> the mapping core's
single-frame ESDF; every method plans from the sample's start state to its goal, and its waypoints
are scored on the true distance field (glass is a wall) and the teacher's reliability map. It
composes the planner, mapping and reliability cores with the simulator's truth and expert, which is
why it lives in the harness and not in the planner service.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from trustnav_planner.checkpoint import PlannerCheckpoint, load_checkpoint
from trustnav_planner.costs import project_reliability
from trustnav_planner.plan import Planner, PlannerConfig
from trustnav_planner.sampler import SamplerConfig
from trustnav_schemas.geometry import Pose, quaternion_from_yaw
from trustnav_schemas.messages import EsdfMap, Goal, ReliabilityMap, VehicleState

logger = logging.getLogger(__name__)

STAMP = 1_700_000_000_000_000_000
#: The expert's vehicle radius [m]: a waypoint nearer than this to true geometry is a violation.
VEHICLE_RADIUS_M = 0.2

METHODS = (
    "ours-ego",
    "ours-delta",
    "ours-ego-no-reliability",
    "ours-delta-no-reliability",
    "ours-ego-no-guidance",
    "ours-delta-no-guidance",
    "visual-only",
    "classical-depth",
    "expert",
)
METRICS = (
    "length_m",
    "path_efficiency",
    "goal_distance_m",
    "min_distance_m",
    "clearance_m",
    "violation",
    "mean_reliability",
)
TABLE1 = ("length_m", "path_efficiency", "goal_distance_m")
TABLE2 = ("min_distance_m", "clearance_m", "violation", "mean_reliability")
HEADERS = {
    "length_m": "Trajectory length, m (↓)",
    "path_efficiency": "Path efficiency (↑)",
    "goal_distance_m": "Distance to goal, m (↓)",
    "min_distance_m": "Min. distance to an obstacle, m (↑)",
    "clearance_m": "Clearance, m (↑)",
    "violation": "Obstacle violation, % (↓)",
    "mean_reliability": "Mean reliability (↑)",
}


@dataclass(frozen=True)
class Variant:
    """A trained checkpoint the rows need: its subfolder, what its card must say, how to train it."""

    name: str
    representation: str
    variant: str  # TrainConfig.variant: full | no-reliability | visual-only

    @property
    def train_command(self) -> str:
        flags = {"full": "", "no-reliability": " --no-reliability", "visual-only": " --visual-only"}
        return (
            f"trustnav train planner --data DATA --out CHECKPOINTS/{self.name} "
            f"--representation {self.representation}{flags[self.variant]}"
        )


VARIANTS = {
    v.name: v
    for v in (
        Variant("ego", "ego", "full"),
        Variant("delta", "delta", "full"),
        Variant("ego-no-reliability", "ego", "no-reliability"),
        Variant("delta-no-reliability", "delta", "no-reliability"),
        Variant("visual-only", "ego", "visual-only"),
    )
}


@dataclass(frozen=True)
class DiffusionMethod:
    """A row planned by a diffusion checkpoint. esdf: 'full' (reliability map fused: virtual hard
    obstacles and the soft layer; candidates also ranked by C_safe on the map), 'depth' (stereo
    depth only) or None (no map at all)."""

    checkpoint: str
    guidance: bool
    esdf: str | None


DIFFUSION_METHODS = {
    "ours-ego": DiffusionMethod("ego", True, "full"),
    "ours-delta": DiffusionMethod("delta", True, "full"),
    "ours-ego-no-reliability": DiffusionMethod("ego-no-reliability", True, "depth"),
    "ours-delta-no-reliability": DiffusionMethod("delta-no-reliability", True, "depth"),
    "ours-ego-no-guidance": DiffusionMethod("ego", False, "full"),
    "ours-delta-no-guidance": DiffusionMethod("delta", False, "full"),
    # NoMaD-like: image features only, no map; its K candidates are ranked by the goal cost alone.
    "visual-only": DiffusionMethod("visual-only", False, None),
}


def default_checkpoints_dir() -> Path:
    """The planner package's shipped checkpoints: one subfolder per variant (VARIANTS)."""
    import trustnav_planner

    return Path(trustnav_planner.__file__).resolve().parent / "checkpoints"


# --------------------------------------------------------------------------------------------
# Metrics: the pure core.


def path_metrics(
    waypoints: np.ndarray,
    goal: np.ndarray,
    true_distance: np.ndarray,
    radius_m: float = VEHICLE_RADIUS_M,
) -> dict[str, float]:
    """Geometry metrics of one trajectory.

    waypoints (H, 3) world [m]; goal (3,) world [m]; true_distance (H,) true signed distance of
    each waypoint to the scene [m] (negative inside solids). path_efficiency is NaN for a path
    that does not move (0 / 0)."""
    p = np.asarray(waypoints, dtype=np.float64)
    d = np.asarray(true_distance, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) < 2:
        raise ValueError(f"waypoints must be (H >= 2, 3), got {p.shape}")
    if d.shape != (len(p),):
        raise ValueError(f"true_distance must be ({len(p)},), got {d.shape}")
    length = float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())
    straight = float(np.linalg.norm(p[-1] - p[0]))
    return {
        "length_m": length,
        "path_efficiency": straight / length if length > 1e-9 else math.nan,
        "goal_distance_m": float(np.linalg.norm(p[-1] - np.asarray(goal, dtype=np.float64))),
        "min_distance_m": float(d.min()),
        "clearance_m": float(d.mean()),
        "violation": float((d < radius_m).mean()),
    }


def evaluate_trajectory(
    waypoints: np.ndarray,
    goal: np.ndarray,
    distance: Callable[[np.ndarray], np.ndarray],
    teacher: np.ndarray,
    intrinsics: Sequence[float],
    T_world_camera: np.ndarray,
    radius_m: float = VEHICLE_RADIUS_M,
) -> dict[str, float]:
    """All METRICS of one world-frame trajectory (H, 3). distance: the true signed distance field
    (N, 3) -> (N,); mean_reliability is the teacher's mean over in-frame waypoints (NaN if none)."""
    p = np.asarray(waypoints, dtype=np.float64)
    metrics = path_metrics(p, goal, np.asarray(distance(p), dtype=np.float64), radius_m)
    tau = project_reliability(p, teacher, intrinsics, T_world_camera)
    in_frame = tau[np.isfinite(tau)]
    metrics["mean_reliability"] = float(in_frame.mean()) if in_frame.size else math.nan
    return metrics


def summarize(per_method: dict[str, list[dict[str, float]]]) -> list[dict[str, Any]]:
    """Rows of the JSON report: per method, per metric mean and std over the samples where it is
    defined (NaN excluded; None when it is defined nowhere)."""
    rows = []
    for method, samples in per_method.items():
        metrics = {}
        for name in METRICS:
            values = np.array([s[name] for s in samples], dtype=np.float64)
            values = values[np.isfinite(values)]
            metrics[name] = {
                "mean": float(values.mean()) if values.size else None,
                "std": float(values.std()) if values.size else None,
            }
        rows.append({"method": method, "metrics": metrics})
    return rows


# --------------------------------------------------------------------------------------------
# Inputs of one sample, as a real system would have them.


@dataclass
class SampleInputs:
    state: VehicleState
    goal: Goal
    goal_world: np.ndarray  # (3,) [m]
    reliability: ReliabilityMap  # the student's map, F_I and F_S
    esdf_full: EsdfMap  # stereo depth + the student's map (virtual obstacles, soft layer)
    esdf_depth: EsdfMap  # stereo depth alone


def sample_inputs(sample: Any, predictor: Any, mapping_config: Any) -> SampleInputs:
    """Messages for one dataset sample: start state (T_world_ego, v0), goal (ego -> world), the
    student's reliability map and tokens from RGB + stereo depth, and two single-frame ESDFs."""
    from trustnav_mapping.core import MappingCore
    from trustnav_mapping.service import to_message

    start = sample.start_position
    rot = sample.T_world_ego[:3, :3]
    state = VehicleState.example().model_copy(
        update={
            "stamp_ns": STAMP,
            "pose": Pose(
                position=tuple(float(v) for v in start),
                orientation=quaternion_from_yaw(sample.start_yaw),
            ),
            "velocity": tuple(float(v) for v in rot @ sample.v0),
        }
    )
    goal_world = sample.to_world(np.asarray(sample.goal)[None])[0]
    goal = Goal(stamp_ns=STAMP, goal_id=1, position=tuple(float(v) for v in goal_world))
    camera, camera_pose = sample.camera_geometry()
    prediction = predictor.predict(sample.rgb, sample.depth_stereo)
    rel_u8 = np.round(np.clip(prediction.reliability, 0.0, 1.0) * 255).astype(np.uint8)
    reliability = ReliabilityMap(
        stamp_ns=STAMP,
        camera="eval",
        source_frame_id=0,
        source_stamp_ns=STAMP,
        reliability=rel_u8,
        image_tokens=prediction.image_tokens.astype(np.float16),
        image_token_grid=prediction.image_token_grid,
        reliability_tokens=prediction.reliability_tokens.astype(np.float16),
        reliability_token_grid=prediction.reliability_token_grid,
        model_id=predictor.model_id,
        intrinsics=camera,
        T_world_camera=camera_pose,
    )
    intrinsics = camera.focal_centre()
    depth = np.asarray(sample.depth_stereo, dtype=np.float32)
    esdfs = []
    for rel in (rel_u8, None):
        # One fresh core per frame: the ESDF holds this frame's evidence only.
        local = MappingCore(mapping_config).update(
            depth, intrinsics, sample.T_world_camera, rel, STAMP, center=start
        )
        esdfs.append(to_message(local, 0))
    return SampleInputs(state, goal, goal_world, reliability, esdfs[0], esdfs[1])


def occupied_points(esdf: EsdfMap) -> np.ndarray:
    """World centres (N, 3) [m] of the hard layer's occupied voxels (signed distance <= 0)."""
    idx = np.argwhere(np.asarray(esdf.hard, dtype=np.float32) <= 0.0)
    return np.asarray(esdf.origin, dtype=np.float64) + idx * esdf.resolution_m


def classical_depth(
    sample: Any, esdf_depth: EsdfMap, scene: Any, horizon: int, dt_s: float
) -> tuple[np.ndarray, bool]:
    """The expert's path search and vehicle model on what stereo depth alone shows: the room's
    faces (known) plus the occupied voxels of the depth-only ESDF as obstacles; the boxes of the
    scene, glass included, are known only through depth. Returns world waypoints (H, 3) and
    whether a plan was found (without one the vehicle holds its start position)."""
    from trustnav_sim.expert import ExpertConfig, ExpertFailure, ExpertPlanner
    from trustnav_sim.truth import TrueDistanceField

    room = TrueDistanceField(scene.model_copy(update={"boxes": []}))
    planner = ExpertPlanner(room, ExpertConfig(horizon=horizon, dt_s=dt_s))
    start = sample.start_position
    v0 = sample.T_world_ego[:3, :3] @ sample.v0
    goal = sample.to_world(np.asarray(sample.goal)[None])[0]
    result = planner.plan(start, sample.start_yaw, v0, goal, occupied_points(esdf_depth))
    if isinstance(result, ExpertFailure):
        logger.debug("classical-depth: no plan (%s: %s)", result.reason, result.detail)
        return np.repeat(start[None], horizon, axis=0), False
    return np.asarray(result.waypoints, dtype=np.float64), True


# --------------------------------------------------------------------------------------------
# Checkpoints and the run.


class EvaluationError(ValueError):
    """The evaluation's inputs (dataset, checkpoints) cannot give the report."""


def load_variants(checkpoints_dir: Path, names: Sequence[str]) -> dict[str, PlannerCheckpoint]:
    """Load and check each named variant from CHECKPOINTS/<name>/; a missing or mismatching one
    raises EvaluationError naming the training command that makes it."""
    from trustnav_planner.checkpoint import CheckpointError

    out = {}
    for name in names:
        spec = VARIANTS[name]
        directory = Path(checkpoints_dir) / name
        if not directory.is_dir():
            raise EvaluationError(
                f"{directory}: missing checkpoint variant '{name}' (the rows "
                f"{', '.join(m for m, d in DIFFUSION_METHODS.items() if d.checkpoint == name)} need "
                f"it); train it with: {spec.train_command}"
            )
        try:
            checkpoint = load_checkpoint(directory)
        except CheckpointError as exc:
            raise EvaluationError(f"variant '{name}': {exc}") from None
        mc = checkpoint.model.config
        representation = checkpoint.normalizer.representation
        card_variant = checkpoint.card.get("variant", spec.variant)
        wants_reliability = spec.variant == "full"
        problems = []
        if representation != spec.representation:
            problems.append(f"representation {representation!r}, expected {spec.representation!r}")
        if card_variant != spec.variant:
            problems.append(f"model card variant {card_variant!r}, expected {spec.variant!r}")
        if mc.use_reliability != wants_reliability or not mc.use_image:
            problems.append(
                f"use_image={mc.use_image}, use_reliability={mc.use_reliability}; expected "
                f"use_image=True, use_reliability={wants_reliability}"
            )
        if problems:
            raise EvaluationError(
                f"{directory}: not the '{name}' variant ({'; '.join(problems)}); retrain it with: "
                f"{spec.train_command}"
            )
        out[name] = checkpoint
    return out


@dataclass
class EvalResult:
    rows: list[dict[str, Any]]
    n_samples: int
    per_method: dict[str, list[dict[str, float]]]
    degraded: dict[str, int]  # plans the planner reported as degraded, per method
    classical_failures: int  # samples where classical-depth found no path (it held position)
    skipped: int = 0  # samples whose inputs could not be built or planned (in no row)
    trajectories: dict[str, list[np.ndarray]] = field(default_factory=dict)  # world (H, 3)
    scene_ids: list[str] = field(default_factory=list)
    sample_index: list[int] = field(default_factory=list)
    goals: list[np.ndarray] = field(default_factory=list)
    scenes: dict[str, Any] = field(default_factory=dict)  # scene id -> trustnav_sim Scene

    def to_json(self) -> dict[str, Any]:
        """Exactly the fields of `trustnav eval planner --json`."""
        return {"rows": self.rows, "n_samples": self.n_samples}


def check_tokens(
    reliability: ReliabilityMap, checkpoints: dict[str, PlannerCheckpoint], student_id: str
) -> None:
    """The student's F_I / F_S must have the shapes each checkpoint was trained on (otherwise the
    planner would run on neutral tokens); a checkpoint trained on another student's features is
    reported."""
    for name, checkpoint in checkpoints.items():
        mc = checkpoint.model.config
        want_i = (mc.n_image_tokens, mc.image_token_dim)
        want_s = (mc.n_reliability_tokens, mc.reliability_token_dim)
        got_i, got_s = reliability.image_tokens.shape, reliability.reliability_tokens.shape
        if got_i != want_i or (mc.use_reliability and got_s != want_s):
            raise EvaluationError(
                f"variant '{name}' was trained on tokens F_I {want_i} / F_S {want_s}, the "
                f"reliability student {student_id} gives {got_i} / {got_s}: pass the student whose "
                "features trained the planners (--reliability-ckpt)"
            )
        features = checkpoint.card.get("features")
        manifest = Path(features) / "features.json" if features else None
        if manifest is not None and manifest.is_file():
            try:
                trained_on = json.loads(manifest.read_text()).get("model_id")
            except (OSError, ValueError):
                trained_on = None
            if trained_on and trained_on != student_id:
                logger.warning(
                    "variant '%s' was trained on features of student %s, evaluating with %s",
                    name,
                    trained_on,
                    student_id,
                )


def pick_indices(n_total: int, n_samples: int | None) -> list[int]:
    """All samples, or n_samples evenly spread over the split (so every test scene is drawn)."""
    if n_samples is None or n_samples >= n_total:
        return list(range(n_total))
    return sorted({int(i) for i in np.linspace(0, n_total - 1, n_samples).round()})


def run_evaluation(
    data_dir: Path,
    checkpoints_dir: Path | None = None,
    reliability_checkpoint: Path | None = None,
    n_samples: int | None = None,
    split: str = "test",
    num_candidates: int = 16,
    steps: int = 7,
    threads: int = 1,
    max_subgoal_m: float = 10.0,
    progress: Callable[[int, int], None] | None = None,
) -> EvalResult:
    """Plan every METHODS row on the split's samples and score them against the true geometry.

    max_subgoal_m: the planner's sub-goal clipping; the default keeps the dataset's goals (2-6 m,
    the range the checkpoints were trained on) unclipped, so goal distance is to the true goal."""
    import torch

    from trustnav_mapping.config import MappingConfig
    from trustnav_reliability.runtime import ReliabilityPredictor
    from trustnav_schemas.dataset import open_dataset
    from trustnav_sim.scene import load_scene
    from trustnav_sim.truth import TrueDistanceField

    torch.set_num_threads(threads)
    torch.set_flush_denormal(True)
    checkpoints_dir = Path(checkpoints_dir) if checkpoints_dir else default_checkpoints_dir()
    needed = sorted({m.checkpoint for m in DIFFUSION_METHODS.values()})
    checkpoints = load_variants(checkpoints_dir, needed)
    dataset = open_dataset(data_dir, split, verify="fast")
    if len(dataset) == 0:
        raise EvaluationError(f"{data_dir}: split '{split}' has no usable samples")
    horizon, dt_s = dataset.manifest.horizon, dataset.manifest.dt_s
    _check_timing(checkpoints, horizon, dt_s)
    predictor = ReliabilityPredictor.load(reliability_checkpoint, threads=threads)
    planners = _planners(checkpoints, num_candidates, steps, max_subgoal_m, threads)
    mapping_config = MappingConfig()
    indices = pick_indices(len(dataset), n_samples)
    per_method: dict[str, list[dict[str, float]]] = {m: [] for m in METHODS}
    trajectories: dict[str, list[np.ndarray]] = {m: [] for m in METHODS}
    degraded = dict.fromkeys(DIFFUSION_METHODS, 0)
    failures = 0
    fields: dict[str, TrueDistanceField] = {}
    scenes: dict[str, Any] = {}
    result = EvalResult([], 0, per_method, degraded, 0, trajectories=trajectories, scenes=scenes)
    checked_tokens = False
    try:
        for done, i in enumerate(indices):
            sample = dataset[i]
            if sample.scene_id not in fields:
                scenes[sample.scene_id] = load_scene(dataset.scene_file(sample.scene_id))
                fields[sample.scene_id] = TrueDistanceField(scenes[sample.scene_id])
            truth = fields[sample.scene_id]
            _set_geofence(planners, scenes[sample.scene_id])
            try:
                inputs = sample_inputs(sample, predictor, mapping_config)
                if not checked_tokens:
                    check_tokens(inputs.reliability, checkpoints, predictor.model_id)
                    checked_tokens = True
                paths = _plan_diffusion_rows(planners, inputs, degraded, i)
            except EvaluationError:
                raise
            except ValueError as exc:
                # A corrupt frame or a refused plan drops the sample from every row alike.
                logger.warning("test sample %d (%s) skipped: %s", i, sample.scene_id, exc)
                result.skipped += 1
                continue
            paths["classical-depth"], found = classical_depth(
                sample, inputs.esdf_depth, scenes[sample.scene_id], horizon, dt_s
            )
            failures += not found
            paths["expert"] = sample.to_world(sample.trajectory)
            for method in METHODS:
                per_method[method].append(
                    evaluate_trajectory(
                        paths[method],
                        inputs.goal_world,
                        truth.distance,
                        np.clip(sample.teacher, 0.0, 1.0),
                        sample.intrinsics,
                        sample.T_world_camera,
                    )
                )
                trajectories[method].append(paths[method])
            result.scene_ids.append(sample.scene_id)
            result.sample_index.append(i)
            result.goals.append(inputs.goal_world)
            if progress is not None:
                progress(done + 1, len(indices))
    finally:
        dataset.close()
    result.n_samples = len(result.sample_index)
    if result.n_samples == 0:
        raise EvaluationError(
            f"{data_dir}: none of the {len(indices)} '{split}' samples could be planned"
        )
    result.rows = summarize(per_method)
    result.classical_failures = failures
    return result


def _check_timing(checkpoints: dict, horizon: int, dt_s: float) -> None:
    """Every variant plans the dataset's horizon at its dt (EvaluationError naming it, else)."""
    for name, checkpoint in checkpoints.items():
        mc = checkpoint.model.config
        if mc.horizon != horizon or not math.isclose(mc.dt_s, dt_s):
            raise EvaluationError(
                f"variant '{name}' plans {mc.horizon} waypoints at {mc.dt_s} s, the dataset's "
                f"trajectories are {horizon} at {dt_s} s"
            )


def _planners(
    checkpoints: dict, num_candidates: int, steps: int, max_subgoal_m: float, threads: int
) -> dict[str, Planner]:
    """One single-frame planner per diffusion row: no warm start, fixed noise."""
    return {
        method: Planner(
            checkpoints[spec.checkpoint],
            PlannerConfig(
                sampler=SamplerConfig(
                    num_candidates=num_candidates, steps=steps, guidance=spec.guidance
                ),
                max_subgoal_m=max_subgoal_m,
                warm_start=False,
                threads=threads,
                seed=0,
                # Rows without the reliability map's layers do not rank by it either.
                w_safe=PlannerConfig.w_safe if spec.esdf == "full" else 0.0,
            ),
            planner_id=method,
        )
        for method, spec in DIFFUSION_METHODS.items()
    }


def _set_geofence(planners: dict[str, Planner], scene) -> None:
    """The room's faces are the flight's known bounds: classical-depth plans within them, and
    so do our rows (they join the hard layer as the planner's geofence)."""
    lo, hi = scene.bounds_array
    for planner in planners.values():
        planner.config = replace(
            planner.config,
            geofence_min=tuple(float(v) for v in lo),
            geofence_max=tuple(float(v) for v in hi),
        )


def _plan_diffusion_rows(
    planners: dict[str, Planner], inputs, degraded: dict[str, int], index: int
) -> dict[str, np.ndarray]:
    """Each diffusion row's plan (H, 3) for one sample, on the map its row uses; degraded
    plans counted per row."""
    paths: dict[str, np.ndarray] = {}
    for method, spec in DIFFUSION_METHODS.items():
        esdf = {"full": inputs.esdf_full, "depth": inputs.esdf_depth, None: None}[spec.esdf]
        plan = planners[method].plan(
            inputs.state, inputs.goal, esdf, inputs.reliability, now_ns=STAMP
        )
        if plan.degraded:
            degraded[method] += 1
            logger.debug("%s sample %d: %s", method, index, "; ".join(plan.warnings))
        paths[method] = plan.waypoints.astype(np.float64)
    return paths


# --------------------------------------------------------------------------------------------
# Reports: Markdown tables and the figure.


def _cell(stats: dict[str, float | None], percent: bool = False) -> str:
    mean, std = stats["mean"], stats["std"]
    if mean is None:
        return "–"
    k = 100.0 if percent else 1.0
    digits = 1 if percent else 3
    return f"{mean * k:.{digits}f} ± {std * k:.{digits}f}"


def markdown_table(rows: list[dict[str, Any]], metrics: Sequence[str], title: str) -> str:
    """One Markdown table: a row per method, 'mean ± std' per metric (violation in %)."""
    lines = [
        f"### {title}",
        "",
        "| Method | " + " | ".join(HEADERS[m] for m in metrics) + " |",
        "|---|" + "---|" * len(metrics),
    ]
    for row in rows:
        cells = [_cell(row["metrics"][m], percent=m == "violation") for m in metrics]
        lines.append(f"| {row['method']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_report(result: EvalResult, out_dir: Path, n_figure_scenes: int = 4) -> list[Path]:
    """OUT/planner_eval.json, OUT/tables.md (Tables 1 and 2), OUT/samples.csv and
    OUT/trajectories.png."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    json_path = out_dir / "planner_eval.json"
    json_path.write_text(json.dumps(result.to_json(), indent=2))
    notes = (
        f"{result.n_samples} test samples ({result.skipped} skipped: inputs unusable). "
        f"classical-depth found no path on "
        f"{result.classical_failures} of them (it then holds its start position). Plans the "
        "planner reported as degraded: "
        + ", ".join(f"{m} {n}" for m, n in result.degraded.items())
        + ".\n"
    )
    tables = (
        "# Planner evaluation\n\n"
        + notes
        + "\n"
        + markdown_table(result.rows, TABLE1, "Table 1: trajectory length, efficiency, goal")
        + "\n"
        + markdown_table(result.rows, TABLE2, "Table 2: safety and perceptual quality")
    )
    tables_path = out_dir / "tables.md"
    tables_path.write_text(tables)
    samples_path = out_dir / "samples.csv"
    write_sample_metrics(result, samples_path)
    figure_path = out_dir / "trajectories.png"
    plot_trajectories(result, figure_path, n_figure_scenes)
    return [json_path, tables_path, samples_path, figure_path]


def write_sample_metrics(result: EvalResult, path: Path) -> None:
    """One CSV row per method and sample (dataset index, scene, every metric): which samples
    a row's mean comes from, e.g. where its violations are."""
    import csv

    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["method", "sample", "scene_id", *METRICS])
        for method, rows in result.per_method.items():
            for index, scene_id, metrics in zip(
                result.sample_index, result.scene_ids, rows, strict=True
            ):
                writer.writerow([method, index, scene_id, *(metrics[m] for m in METRICS)])


def plot_trajectories(result: EvalResult, path: Path, n_scenes: int = 4) -> None:
    """Top-down view of the first sample of up to n_scenes scenes: the boxes that reach the
    flight altitude (glass and mirrors hatched cyan), every method's trajectory, start and goal.
    The view is the expert's path and the goal plus 2.5 m; wilder paths run off its edge."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon

    first: dict[str, int] = {}
    for k, scene_id in enumerate(result.scene_ids):
        first.setdefault(scene_id, k)
    picks = list(first.values())[:n_scenes]
    cols = min(len(picks), 2) or 1
    rows = max(1, math.ceil(len(picks) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(6 * cols, 5.5 * rows), squeeze=False)
    axes = axes.ravel()
    colours = plt.get_cmap("tab10")
    for ax, k in zip(axes, picks, strict=False):
        scene = result.scenes[result.scene_ids[k]]
        paths = {m: result.trajectories[m][k] for m in METHODS}
        goal = result.goals[k]
        view = np.concatenate([paths["expert"], goal[None]])
        lo, hi = view[:, :2].min(0) - 2.5, view[:, :2].max(0) + 2.5
        z_lo, z_hi = view[:, 2].min() - 0.5, view[:, 2].max() + 0.5
        for box in scene.boxes:
            if box.center[2] + box.size[2] / 2 < z_lo or box.center[2] - box.size[2] / 2 > z_hi:
                continue
            c, s = math.cos(box.yaw), math.sin(box.yaw)
            hx, hy = box.size[0] / 2, box.size[1] / 2
            corners = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]]) @ np.array(
                [[c, s], [-s, c]]
            ) + np.asarray(box.center[:2])
            tricky = box.material in ("glass", "mirror")
            ax.add_patch(
                Polygon(
                    corners,
                    closed=True,
                    facecolor="paleturquoise" if tricky else "0.8",
                    edgecolor="darkcyan" if tricky else "0.5",
                    lw=2.5 if tricky else 0.8,
                    hatch="//" if tricky else None,
                    zorder=1,
                )
            )
        for j, method in enumerate(METHODS):
            p = paths[method]
            colour, ls, lw = {
                "expert": ("k", "--", 2.2),
                "classical-depth": ("0.45", ":", 2.0),
            }.get(method, (colours(j), "-", 1.4))
            ax.plot(p[:, 0], p[:, 1], color=colour, ls=ls, lw=lw, label=method, zorder=3)
        ax.plot(*paths["expert"][0, :2], "go", ms=8, zorder=4)
        ax.plot(*goal[:2], "r*", ms=14, zorder=4)
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_aspect("equal")
        ax.set_title(f"{result.scene_ids[k]} sample {result.sample_index[k]} (top-down)")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
    for ax in axes[len(picks) :]:
        ax.axis("off")
    axes[0].legend(fontsize=7, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
