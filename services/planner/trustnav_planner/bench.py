"""Plan latency benchmark: full guided plans of K candidates from noise (default steps) and warm-
started replans (fast steps), on a synthetic scene, through the same Planner.plan the service runs.

Also reports what the fast setting costs in quality on that scene (chosen-candidate costs). The
optional quality run on a dataset (fast_sampling_quality) scores against the simulator's true
geometry and imports trustnav_sim when it runs; the rest of the planner never imports it.
"""

from __future__ import annotations

import logging
import resource
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from trustnav_planner.checkpoint import PlannerCheckpoint, load_checkpoint
from trustnav_planner.model import ConditionalUnet1D, DenoiserConfig, count_parameters
from trustnav_planner.plan import Planner, PlannerConfig
from trustnav_planner.representation import Normalizer
from trustnav_planner.sampler import NoiseScheduleConfig, SamplerConfig
from trustnav_schemas.geometry import Intrinsics, Pose, optical_pose, quaternion_from_yaw
from trustnav_schemas.messages import EsdfMap, Goal, ReliabilityMap, VehicleState

logger = logging.getLogger(__name__)

STAMP = 1_700_000_000_000_000_000


@dataclass
class BenchResult:
    default_ms: list[float]
    fast_ms: list[float]
    k: int
    steps: int
    fast_steps: int
    peak_rss_mb: float
    parameters: int
    quality: dict[str, dict[str, float]]
    # CPU time of each default plan: on a machine shared with other work it estimates what the
    # wall time would be on idle cores (with threads=1).
    default_cpu_ms: list[float]

    def to_json(self) -> dict:
        """Exactly the fields of `trustnav bench planner --json`."""

        def stats(values: list[float]) -> dict[str, float]:
            return {
                "p50": float(np.percentile(values, 50)),
                "p95": float(np.percentile(values, 95)),
            }

        return {
            "plan_ms": {"default": stats(self.default_ms), "fast": stats(self.fast_ms)},
            "k": self.k,
            "steps": {"default": self.steps, "fast": self.fast_steps},
            "peak_rss_mb": self.peak_rss_mb,
        }


def random_checkpoint(config: DenoiserConfig | None = None) -> PlannerCheckpoint:
    """An untrained default-size planner: the network cost is the same as a trained one's."""
    torch.manual_seed(0)
    config = config or DenoiserConfig()
    t = np.arange(config.horizon) * config.dt_s
    lines = np.stack([np.stack([v * t, y * t, 0.1 * t], -1) for v, y in ((0.5, -0.6), (1.5, 0.6))])
    return PlannerCheckpoint(
        ConditionalUnet1D(config), Normalizer.fit(lines, "ego"), NoiseScheduleConfig(), {}
    )


def synthetic_scene(
    checkpoint: PlannerCheckpoint,
) -> tuple[VehicleState, Goal, EsdfMap, ReliabilityMap]:
    """A vehicle at 1.5 m facing +x, a goal 3 m ahead behind a pillar, an 8 x 8 x 3 m ESDF at 0.1 m."""
    res, shape, origin = 0.1, (80, 80, 30), (-2.0, -4.0, 0.0)
    axes = [origin[i] + res * np.arange(shape[i]) for i in range(3)]
    x, y = np.meshgrid(axes[0], axes[1], indexing="ij")
    pillar = np.hypot(x - 1.5, y) - 0.4
    hard = np.broadcast_to(np.clip(pillar, -2, 2)[:, :, None], shape).astype(np.float16)
    soft = np.broadcast_to(
        np.clip(np.hypot(x - 1.5, y - 1.0) - 0.3, -2, 2)[:, :, None], shape
    ).astype(np.float16)
    state = VehicleState.example().model_copy(
        update={
            "stamp_ns": STAMP,
            "pose": Pose(position=(0.0, 0.0, 1.5), orientation=quaternion_from_yaw(0.0)),
        }
    )
    goal = Goal(stamp_ns=STAMP, goal_id=1, position=(3.0, 0.0, 1.5))
    esdf = EsdfMap(
        stamp_ns=STAMP,
        source_frame_id=0,
        origin=origin,
        resolution_m=res,
        truncation_m=2.0,
        hard=hard,
        soft=soft,
        observed=np.ones(shape, np.uint8),
        used_reliability=True,
    )
    mc = checkpoint.model.config
    rng = np.random.default_rng(0)
    rel = ReliabilityMap(
        stamp_ns=STAMP,
        camera="bench",
        source_frame_id=0,
        source_stamp_ns=STAMP,
        reliability=np.full((48, 64), 230, np.uint8),
        image_tokens=rng.normal(size=(mc.n_image_tokens, mc.image_token_dim)).astype(np.float16),
        image_token_grid=(1, mc.n_image_tokens),
        reliability_tokens=np.full(
            (mc.n_reliability_tokens, mc.reliability_token_dim), 0.9, np.float16
        ),
        reliability_token_grid=(1, mc.n_reliability_tokens),
        model_id="bench",
        # A 64x48 px camera (77 degrees across) on the vehicle, facing +x.
        intrinsics=Intrinsics(width=64, height=48, fx=40.0, fy=40.0, cx=31.5, cy=23.5),
        T_world_camera=Pose.from_matrix(optical_pose((0.0, 0.0, 1.5), yaw=0.0)),
    )
    return state, goal, esdf, rel


def run_bench(
    checkpoint_dir: Path | None = None,
    k: int = 16,
    steps: int = 7,
    fast_steps: int = 4,
    repeats: int = 20,
    warmup: int = 3,
    threads: int = 1,
    backend: str = "onnx",
) -> BenchResult:
    """Time ``repeats`` default plans and as many warm-started fast replans 0.1 s later, the
    denoiser run by ``backend`` (SamplerConfig.backend)."""
    torch.set_flush_denormal(True)
    checkpoint = (
        load_checkpoint(checkpoint_dir) if checkpoint_dir is not None else random_checkpoint()
    )
    sampler = SamplerConfig(num_candidates=k, steps=steps, fast_steps=fast_steps, backend=backend)
    planner = Planner(
        checkpoint, PlannerConfig(sampler=sampler, threads=threads, seed=0), planner_id="bench"
    )
    state, goal, esdf, rel = synthetic_scene(checkpoint)
    later = state.model_copy(update={"stamp_ns": STAMP + 100_000_000})
    default_ms, fast_ms, cpu_ms = [], [], []
    quality: dict[str, list[dict[str, float]]] = {"default": [], "fast": []}
    for i in range(warmup + repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        first = planner.plan(state, goal, esdf, rel, now_ns=STAMP)
        t1, c1 = time.perf_counter(), time.process_time()
        second = planner.plan(later, goal, esdf, rel, now_ns=STAMP + 100_000_000, previous=first)
        t2 = time.perf_counter()
        if i >= warmup:
            default_ms.append((t1 - t0) * 1e3)
            fast_ms.append((t2 - t1) * 1e3)
            cpu_ms.append((c1 - c0) * 1e3)
            quality["default"].append(first.cost_terms)
            quality["fast"].append(second.cost_terms)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    summary = {
        name: {
            term: float(np.mean([q[term] for q in rows]))
            for term in ("total", "obs", "goal", "perc")
        }
        for name, rows in quality.items()
    }
    return BenchResult(
        default_ms,
        fast_ms,
        k,
        steps,
        fast_steps,
        peak,
        count_parameters(checkpoint.model),
        summary,
        cpu_ms,
    )


def _sample_inputs(
    sample,
    image_tokens: np.ndarray,
    checkpoint: PlannerCheckpoint,
    field,
    extent_m: float,
    res: float,
):
    """Messages for one dataset sample: start state, goal, an ESDF of the TRUE geometry around the
    start (hard layer; soft layer free), and a reliability map carrying F_I and F_S (from the teacher)."""
    from trustnav_schemas.concepts import reliability_patch_tokens

    start = sample.start_position
    yaw = sample.start_yaw
    rot = sample.T_world_ego[:3, :3]
    state = VehicleState.example().model_copy(
        update={
            "stamp_ns": STAMP,
            "pose": Pose(position=tuple(start), orientation=quaternion_from_yaw(yaw)),
            "velocity": tuple(float(v) for v in rot @ sample.v0),
        }
    )
    goal = Goal(
        stamp_ns=STAMP,
        goal_id=1,
        position=tuple(float(v) for v in sample.to_world(sample.goal[None])[0]),
    )
    n = round(2 * extent_m / res)
    nz = round(3.0 / res)
    origin = (start[0] - extent_m, start[1] - extent_m, max(0.05, start[2] - 1.5))
    hard = field.grid(origin, res, (n, n, nz))
    esdf = EsdfMap(
        stamp_ns=STAMP,
        source_frame_id=0,
        origin=tuple(float(v) for v in origin),
        resolution_m=res,
        truncation_m=2.0,
        hard=np.clip(hard, -2, 2).astype(np.float32),
        soft=np.full(hard.shape, 2.0, np.float32),
        observed=np.ones(hard.shape, np.uint8),
        used_reliability=True,
    )
    mc = checkpoint.model.config
    grid = (8, 10) if mc.n_reliability_tokens == 80 else (1, mc.n_reliability_tokens)
    side = round(mc.reliability_token_dim**0.5)
    camera, camera_pose = sample.camera_geometry()
    rel = ReliabilityMap(
        stamp_ns=STAMP,
        camera="eval",
        source_frame_id=0,
        source_stamp_ns=STAMP,
        reliability=(np.clip(sample.teacher, 0, 1) * 255).astype(np.uint8),
        image_tokens=image_tokens.astype(np.float16),
        image_token_grid=(1, image_tokens.shape[0]),
        reliability_tokens=reliability_patch_tokens(sample.teacher, grid, side).astype(np.float16),
        reliability_token_grid=grid,
        model_id="teacher",
        intrinsics=camera,
        T_world_camera=camera_pose,
    )
    return state, goal, esdf, rel


class SimulatorMissing(RuntimeError):
    """The quality part of the bench scores plans on the simulator's true geometry, and the
    simulator (trustnav_sim) is not installed: the planner service never needs it for flight."""


def simulator_truth():
    """(load_scene, TrueDistanceField) from trustnav_sim, imported only when a quality run asks."""
    try:
        from trustnav_sim.scene import load_scene
        from trustnav_sim.truth import TrueDistanceField
    except ImportError as error:
        raise SimulatorMissing(
            f"bench planner --quality-data scores plans on the scenes' true geometry and needs the "
            f"simulator ({error}); install it with the evaluation harness "
            f"(pip install -e sim -e evaluation, or scripts/setup.sh)"
        ) from None
    return load_scene, TrueDistanceField


def fast_sampling_quality(
    checkpoint_dir: Path,
    data_dir: Path,
    features_dir: Path | None = None,
    split: str = "test",
    n_samples: int = 20,
    k: int = 16,
    steps: int = 7,
    fast_steps: int = 4,
    threads: int = 1,
    radius_m: float = 0.3,
) -> dict[str, dict[str, float]]:
    """What fewer steps cost, on dataset samples with the TRUE geometry as the ESDF (guidance and
    scoring alike): default plans from noise, fast plans from noise, and fast plans warm-started
    from the default plan one waypoint later. Per setting: mean goal distance to the (sub-)goal,
    min clearance, violation share (true distance < radius), plan ms."""
    from trustnav_schemas.dataset import open_dataset

    load_scene, TrueDistanceField = simulator_truth()
    checkpoint = load_checkpoint(checkpoint_dir)
    features_dir = Path(features_dir) if features_dir is not None else Path(data_dir) / "features"
    with np.load(features_dir / f"{split}.npz") as npz:
        image_tokens = npz["image_tokens"].astype(np.float32)
    dataset = open_dataset(data_dir, split, verify="fast")
    planners = {
        name: Planner(
            checkpoint,
            PlannerConfig(
                sampler=SamplerConfig(num_candidates=k, steps=s, fast_steps=fast_steps),
                threads=threads,
                seed=0,
            ),
            planner_id=name,
        )
        for name, s in (("default", steps), ("fast-cold", fast_steps))
    }
    rows: dict[str, list[dict[str, float]]] = {"default": [], "fast-cold": [], "fast-warm": []}
    fields: dict[str, TrueDistanceField] = {}
    for i in range(min(n_samples, len(dataset))):
        sample = dataset[i]
        if sample.scene_id not in fields:
            fields[sample.scene_id] = TrueDistanceField(
                load_scene(dataset.scene_file(sample.scene_id))
            )
        field = fields[sample.scene_id]
        state, goal, esdf, rel = _sample_inputs(
            sample, image_tokens[i], checkpoint, field, 5.0, 0.1
        )
        default = planners["default"].plan(state, goal, esdf, rel, now_ns=STAMP)
        cold = planners["fast-cold"].plan(state, goal, esdf, rel, now_ns=STAMP)
        dt_ns = int(default.dt_s * 1e9)
        moved = state.model_copy(
            update={
                "stamp_ns": STAMP + dt_ns,
                "pose": Pose(
                    position=tuple(float(v) for v in default.waypoints[1]),
                    orientation=state.pose.orientation,
                ),
            }
        )
        warm = planners["default"].plan(
            moved, goal, esdf, rel, now_ns=STAMP + dt_ns, previous=default
        )
        for name, traj in (("default", default), ("fast-cold", cold), ("fast-warm", warm)):
            true = field.distance(traj.waypoints.astype(np.float64))
            rows[name].append(
                {
                    "subgoal_distance_m": float(traj.cost_terms["goal"]) ** 0.5,
                    "min_clearance_m": float(true.min()) - radius_m,
                    "violation": float((true < radius_m).mean()),
                    "plan_ms": traj.latency_ms,
                }
            )
    dataset.close()
    return {
        name: {m: float(np.mean([r[m] for r in values])) for m in values[0]}
        for name, values in rows.items()
        if values
    }
