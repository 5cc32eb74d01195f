"""Dataset generation: scenes -> rendered observations, teacher maps and flown expert trajectories.

The paper's four-stage pipeline, one shard per scene, seeded by (dataset seed, scene index) so a
shard is the same on any machine and a cluster splits the scene range across jobs. The format
itself (manifest, shards, reader) lives in trustnav_schemas.dataset.
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import logging
import math
import os
import re
import signal
import subprocess
import time
from collections import Counter
from collections.abc import Callable
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from trustnav_schemas.dataset import (
    FORMAT_NAME,
    FORMAT_VERSION,
    MANIFEST_FILE,
    SCENES_DIR,
    SHARDS_DIR,
    SPLITS,
    DatasetError,
    ShardRecord,
    read_manifest,
    verify_shard,
    write_manifest,
    write_shard,
)
from trustnav_sim.expert import (
    DROP_REASONS,
    ExpertConfig,
    ExpertFailure,
    ego_pose,
    ego_rotation,
    world_to_ego,
)
from trustnav_sim.families import reserved_seed_problem
from trustnav_sim.materials import MATERIAL_NAMES
from trustnav_sim.scene import (
    Scene,
    SceneConfig,
    SceneError,
    generate_scene,
    load_scene,
    save_scene,
)

logger = logging.getLogger(__name__)

#: Scenes per block that is split into train/val/test in exact proportion.
SPLIT_BLOCK = 20

#: [s] between manifest refreshes during a run (the full manifest is written at the end).
MANIFEST_INTERVAL_S = 30.0

#: Reasons a sampling attempt is dropped, beyond the expert's (DROP_REASONS).
SAMPLING_DROPS = ("no_free_start", "no_free_goal")


@dataclass(frozen=True)
class SamplingConfig:
    """How start poses, goals and start velocities are drawn (SI units, angles in rad)."""

    altitude_m: tuple[float, float] = (0.8, 2.0)  # start and goal height above the floor
    start_clearance_m: float = 0.6  # minimum true distance of the start from any surface
    goal_distance_m: tuple[float, float] = (2.0, 6.0)
    goal_fov_fraction: float = 0.8  # goals lie within this share of the half fields of view
    v0_max_mps: float = 1.5
    v0_max_angle_rad: float = math.radians(60.0)  # v0 direction around the heading
    v0_max_vertical_mps: float = 0.2
    starts_per_sample: int = 10  # rendered start poses tried per sample before giving up
    goals_per_start: int = 3

    def __post_init__(self) -> None:
        for name in ("altitude_m", "goal_distance_m"):
            lo, hi = getattr(self, name)
            if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= hi):
                raise ValueError(
                    f"SamplingConfig.{name} must be (min, max) with 0 < min <= max, got {(lo, hi)}"
                )
        if not 0 < self.goal_fov_fraction <= 1:
            raise ValueError(
                f"SamplingConfig.goal_fov_fraction must be in (0, 1], got {self.goal_fov_fraction}"
            )
        for name in ("start_clearance_m", "v0_max_mps", "v0_max_angle_rad", "v0_max_vertical_mps"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ValueError(f"SamplingConfig.{name} must be >= 0, got {getattr(self, name)!r}")
        for name in ("starts_per_sample", "goals_per_start"):
            if getattr(self, name) < 1:
                raise ValueError(f"SamplingConfig.{name} must be >= 1, got {getattr(self, name)!r}")


@dataclass(frozen=True)
class DatasetConfig:
    """Everything that decides a dataset's content. Two runs with equal configs write equal shards;
    ``scene_start``/``scenes`` only choose which shards a run writes (a cluster job's range)."""

    seed: int = 0
    scenes: int = 10
    samples_per_scene: int = 16
    scene_start: int = 0
    width: int = 320
    height: int = 240
    split: tuple[float, float, float] = (0.8, 0.1, 0.1)  # train, val, test shares of the scenes
    compress: bool = False
    scene: SceneConfig = field(default_factory=SceneConfig)
    expert: ExpertConfig = field(default_factory=ExpertConfig)
    sampling: SamplingConfig = field(default_factory=SamplingConfig)

    def __post_init__(self) -> None:
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"DatasetConfig.seed must be an integer >= 0, got {self.seed!r}")
        if self.scenes < 1 or self.samples_per_scene < 1 or self.scene_start < 0:
            raise ValueError(
                "DatasetConfig: scenes and samples_per_scene must be >= 1 and scene_start >= 0, got "
                f"{self.scenes}, {self.samples_per_scene}, {self.scene_start}"
            )
        if self.width < 16 or self.height < 16:
            raise ValueError(
                f"DatasetConfig: resolution must be at least 16x16, got {self.width}x{self.height}"
            )
        if (
            len(self.split) != 3
            or min(self.split) < 0
            or not math.isclose(sum(self.split), 1.0, abs_tol=1e-6)
        ):
            raise ValueError(
                f"DatasetConfig.split must be three shares >= 0 summing to 1, got {self.split}"
            )

    def content(self) -> dict[str, Any]:
        """The part of the config that decides shard content (the range is excluded)."""
        data = {
            "seed": self.seed,
            "samples_per_scene": self.samples_per_scene,
            "resolution": [self.width, self.height],
            "split": list(self.split),
            "compress": self.compress,
            "scene": self.scene.model_dump(mode="json"),
            "expert": asdict(self.expert),
            "sampling": _jsonable(asdict(self.sampling)),
        }
        return json.loads(json.dumps(data))


@dataclass(frozen=True)
class SceneSource:
    """Where scene ``index`` comes from: generated from its seed, or a user's scene file."""

    index: int
    scene_id: str
    seed: int
    file: str | None = None

    def load(self, config: SceneConfig) -> Scene:
        return load_scene(self.file) if self.file else generate_scene(self.seed, config)


def scene_seed(seed: int, index: int) -> int:
    """The generator seed of scene ``index`` of a dataset with ``seed`` (independent of ranges)."""
    return int(np.random.SeedSequence([seed, index]).generate_state(1, np.uint32)[0])


def reserved_seed_error(config: DatasetConfig, scene_files: Path | None = None) -> str | None:
    """Why ``config`` may not be generated, or None: its seed lies in a range reserved for
    closed-loop evaluation (families.py). The warehouse generator draws its scenes from other
    streams than the evaluation families, so a scene seed derived from an allowed dataset seed
    never rebuilds an evaluation layout."""
    problem = reserved_seed_problem(config.seed)
    if problem is not None:
        return f"{problem}: datasets never train on it; choose another --seed"
    return None


def scene_split(index: int, shares: tuple[float, float, float]) -> str:
    """train/val/test for scene ``index``: every block of SPLIT_BLOCK consecutive scenes is split
    in exact proportion, interleaved so the running counts stay closest to the shares (train
    first). Scenes are independent draws, so a fixed pattern biases nothing; splits never share
    a scene, small datasets still train, and a job's range does not change any split."""
    slot = index % SPLIT_BLOCK
    counts = [0, 0, 0]
    for k in range(slot + 1):
        deficits = [shares[j] * (k + 1) - counts[j] for j in range(3)]
        chosen = max(range(3), key=lambda j: (deficits[j], -j))
        counts[chosen] += 1
    return SPLITS[chosen]


def scene_sources(config: DatasetConfig, scene_files: Path | None = None) -> list[SceneSource]:
    """The scenes a run covers: indices scene_start .. scene_start + scenes - 1 (of the sorted
    files in ``scene_files`` when given)."""
    indices = range(config.scene_start, config.scene_start + config.scenes)
    if scene_files is None:
        return [
            SceneSource(i, f"gen-{config.seed}-{i:06d}", scene_seed(config.seed, i))
            for i in indices
        ]
    if not Path(scene_files).is_dir():
        raise DatasetError(f"{scene_files}: not a directory of scene files")
    files = sorted(Path(scene_files).glob("*.json"))
    if not files:
        raise DatasetError(f"{scene_files}: no scene files (*.json) found")
    if indices.stop > len(files):
        raise DatasetError(
            f"{scene_files}: holds {len(files)} scene files, the run asks for scenes {indices.start}..{indices.stop - 1}"
        )
    sources = []
    for i in indices:
        try:
            load_scene(files[i])  # a malformed file fails here, naming its field, before any work
        except SceneError as error:
            raise DatasetError(str(error)) from None
        stem = re.sub(r"[^A-Za-z0-9_.-]", "_", files[i].stem)[:48]
        sources.append(
            SceneSource(i, f"file-{i:06d}-{stem}", scene_seed(config.seed, i), str(files[i]))
        )
    return sources


def shard_file(index: int) -> str:
    return f"{SHARDS_DIR}/shard-{index:06d}.npz"


def record_file(index: int) -> str:
    return f"{SHARDS_DIR}/shard-{index:06d}.json"


# --- one scene -> one shard --------------------------------------------------------------------


def generate_samples(
    scene: Scene, source: SceneSource, config: DatasetConfig
) -> tuple[list[dict[str, Any]], Counter]:
    """Render, label and plan ``config.samples_per_scene`` samples in ``scene``.

    Returns the samples (dicts of SAMPLE_FIELDS) and the count of dropped attempts per reason."""
    from trustnav_schemas.geometry import optical_pose
    from trustnav_sim.camera import CameraModel
    from trustnav_sim.expert import ExpertPlanner, virtual_obstacles
    from trustnav_sim.render import Renderer
    from trustnav_sim.teacher import MaterialTeacher
    from trustnav_sim.truth import TrueDistanceField

    cfg, sampling = config.expert, config.sampling
    camera = CameraModel(config.width, config.height)
    renderer = Renderer(scene, camera)
    teacher = MaterialTeacher()
    truth = TrueDistanceField(scene)
    planner = ExpertPlanner(truth, cfg)
    rng = np.random.default_rng([config.seed, source.index, 1])
    lo, hi = scene.bounds_array
    floor = lo[2]
    half_h = math.radians(camera.hfov_deg) / 2 * sampling.goal_fov_fraction
    half_v = math.radians(camera.vfov_deg) / 2 * sampling.goal_fov_fraction
    goal_clearance = cfg.radius_m + cfg.margin_m
    samples: list[dict[str, Any]] = []
    dropped: Counter = Counter()
    attempts = config.samples_per_scene * sampling.starts_per_sample
    for _ in range(attempts):
        if len(samples) == config.samples_per_scene:
            break
        start = _free_start(rng, truth, lo, hi, floor, sampling)
        if start is None:
            dropped["no_free_start"] += 1
            continue
        yaw = float(rng.uniform(-math.pi, math.pi))
        T_world_camera = optical_pose(start, yaw)
        obs = renderer.observe(T_world_camera)
        reliability = teacher.reliability(obs.rgb, obs.depth_stereo, obs.material, obs.saturation)
        virtual = virtual_obstacles(
            reliability,
            obs.depth_true,
            obs.intrinsics,
            T_world_camera,
            cfg.virtual_band_m,
            cfg.virtual_stride_px,
        )
        for _ in range(sampling.goals_per_start):
            goal = _goal_in_view(
                rng, truth, start, yaw, half_h, half_v, lo, hi, floor, sampling, goal_clearance
            )
            if goal is None:
                dropped["no_free_goal"] += 1
                continue
            v0 = _start_velocity(rng, yaw, sampling)
            result = planner.plan(start, yaw, v0, goal, virtual)
            if isinstance(result, ExpertFailure):
                dropped[result.reason] += 1
                continue
            samples.append(
                {
                    "rgb": obs.rgb,
                    "depth_stereo": obs.depth_stereo,
                    "depth_true": obs.depth_true,
                    "material": obs.material,
                    "teacher": reliability,
                    "intrinsics": np.asarray(obs.intrinsics, dtype=np.float64),
                    "T_world_camera": T_world_camera,
                    "T_world_ego": ego_pose(start, yaw),
                    "v0": v0 @ ego_rotation(yaw),  # a velocity: rotated, not moved
                    "goal": world_to_ego(goal, start, yaw),
                    "trajectory": world_to_ego(result.waypoints, start, yaw),
                    "scene_id": np.array(source.scene_id),
                }
            )
            break
    if len(samples) < config.samples_per_scene:
        logger.warning(
            "scene %s: only %d of %d samples after %d attempts (dropped %s)",
            source.scene_id,
            len(samples),
            config.samples_per_scene,
            attempts,
            dict(dropped),
        )
    return samples, dropped


def _free_start(
    rng, truth, lo, hi, floor, sampling: SamplingConfig, tries: int = 50
) -> np.ndarray | None:
    margin = sampling.start_clearance_m
    for _ in range(tries):
        p = rng.uniform(lo + margin, hi - margin)
        p[2] = floor + rng.uniform(*sampling.altitude_m)
        if truth.distance(p[None])[0] >= sampling.start_clearance_m:
            return p
    return None


def _goal_in_view(
    rng,
    truth,
    start,
    yaw,
    half_h,
    half_v,
    lo,
    hi,
    floor,
    sampling,
    clearance: float,
    tries: int = 20,
) -> np.ndarray | None:
    """A goal 2-6 m away within the field of view, in the altitude band, inside the room and clear
    of true geometry by ``clearance`` (cheap draws, so a rendered start is not wasted)."""
    for _ in range(tries):
        distance = rng.uniform(*sampling.goal_distance_m)
        azimuth = yaw + rng.uniform(-half_h, half_h)
        # The goal's height stays in the altitude band; its elevation angle must stay in view.
        z = floor + rng.uniform(*sampling.altitude_m)
        dz = z - start[2]
        horizontal = math.sqrt(max(distance**2 - dz**2, 0.0))
        if horizontal < 1e-6 or abs(math.atan2(dz, horizontal)) > half_v:
            continue
        goal = np.array(
            [
                start[0] + horizontal * math.cos(azimuth),
                start[1] + horizontal * math.sin(azimuth),
                z,
            ]
        )
        if np.any(goal < lo + clearance) or np.any(goal > hi - clearance):
            continue
        if truth.distance(goal[None])[0] >= clearance:
            return goal
    return None


def _start_velocity(rng, yaw: float, sampling: SamplingConfig) -> np.ndarray:
    speed = rng.uniform(0.0, sampling.v0_max_mps)
    heading = yaw + rng.uniform(-sampling.v0_max_angle_rad, sampling.v0_max_angle_rad)
    vz = rng.uniform(-sampling.v0_max_vertical_mps, sampling.v0_max_vertical_mps)
    return np.array([speed * math.cos(heading), speed * math.sin(heading), vz])


def generate_shard(directory: Path, source: SceneSource, config: DatasetConfig) -> ShardRecord:
    """Generate scene ``source`` into directory: its scene file, its shard and the shard's record.

    The record JSON is written last, so a shard without one is unfinished."""
    t0 = time.perf_counter()
    scene = source.load(config.scene)
    (directory / SCENES_DIR).mkdir(parents=True, exist_ok=True)
    save_scene(scene, directory / SCENES_DIR / f"{source.scene_id}.json")
    samples, dropped = generate_samples(scene, source, config)
    record = write_shard(
        directory,
        shard_file(source.index),
        samples,
        scene_id=source.scene_id,
        scene_index=source.index,
        split=scene_split(source.index, config.split),
        resolution=(config.width, config.height),
        horizon=config.expert.horizon,
        compress=config.compress,
        dropped=dict(dropped),
    )
    payload = {
        "fingerprint": config.content(),
        "record": record.to_json(),
        "seconds": time.perf_counter() - t0,
    }
    _atomic_write(
        directory / record_file(source.index), json.dumps(payload, indent=1, sort_keys=True)
    )
    return record


def _worker_init() -> None:
    # Each worker owns one core's worth of work: library thread pools would only contend.
    import cv2

    cv2.setNumThreads(1)
    # A worker must not outlive a generator that was killed outright (Linux: SIGTERM on its death).
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


def warm_up(_: int = 0) -> None:
    """Import the heavy modules in a worker, so benchmarks keep start-up out of the timing."""
    from trustnav_sim import render, teacher  # noqa: F401

    # Hold the worker briefly, so each warm-up task lands on a different worker.
    time.sleep(0.5)


def _generate_shard_task(directory: str, source: SceneSource, config: DatasetConfig) -> ShardRecord:
    return generate_shard(Path(directory), source, config)


# --- a run: many shards, resumable --------------------------------------------------------------


def finished_record(
    directory: Path, source: SceneSource, config: DatasetConfig
) -> ShardRecord | None:
    """The record of a verified, finished shard for ``source``, or None if it must be (re)made.

    A shard written with a different config raises DatasetError: mixing content is never silent."""
    path = directory / record_file(source.index)
    if not path.is_file():
        return None
    try:
        payload = json.loads(path.read_text())
        record = ShardRecord.from_json(payload["record"], str(path))
        fingerprint = payload["fingerprint"]
    except (OSError, ValueError, KeyError, TypeError) as error:
        logger.warning(
            "regenerating %s: its record is unreadable (%s)", shard_file(source.index), error
        )
        return None
    if fingerprint != config.content():
        raise DatasetError(
            f"{path}: written with a different dataset config (seed, resolution, samples per scene or "
            "generator settings); use a new --out directory"
        )
    if record.scene_id != source.scene_id:
        raise DatasetError(
            f"{path}: holds scene {record.scene_id!r}, this run expects {source.scene_id!r}"
        )
    reason = verify_shard(
        directory, record, (config.width, config.height), config.expert.horizon, full=True
    )
    if reason is not None:
        logger.warning("regenerating %s: %s", record.file, reason)
        return None
    return record


def build_manifest(
    directory: Path, config: DatasetConfig, scene_files: Path | None, version: str | None = None
) -> dict[str, Any]:
    """The manifest over every finished shard record in directory/shards (any job's range).
    ``version``: the code version to record (default: ask git)."""
    records: list[ShardRecord] = []
    seconds = 0.0
    for path in sorted((directory / SHARDS_DIR).glob("shard-*.json")):
        try:
            payload = json.loads(path.read_text())
            if payload["fingerprint"] != config.content():
                raise DatasetError(f"{path}: written with a different dataset config")
            records.append(ShardRecord.from_json(payload["record"], str(path)))
            seconds += float(payload.get("seconds", 0.0))
        except (OSError, ValueError, KeyError, TypeError) as error:
            logger.warning("leaving %s out of the manifest: %s", path, error)
    dropped: Counter = Counter()
    for r in records:
        dropped.update(r.dropped)
    splits, per_split = _split_summary(records)
    return {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "code_version": version or code_version(),
        "created_unix_s": time.time(),
        "seed": config.seed,
        "resolution": [config.width, config.height],
        "horizon": config.expert.horizon,
        "dt_s": config.expert.dt_s,
        "frames": {
            "trajectory": "ego: origin at the start, z up, x along the start heading",
            "T_world_camera": "camera optical (x right, y down, z forward) -> world ENU",
            "T_world_ego": "ego -> world ENU",
        },
        "material_names": {str(k): v for k, v in MATERIAL_NAMES.items()},
        "config": config.content(),
        "scene_files": str(scene_files) if scene_files else None,
        "scene_seeds": {r.scene_id: scene_seed(config.seed, r.scene_index) for r in records},
        "splits": splits,
        "shards": [r.to_json() for r in sorted(records, key=lambda r: r.scene_index)],
        "counts": {
            "scenes": len(records),
            "samples": sum(r.samples for r in records),
            "per_split": per_split,
            "dropped": {k: dropped.get(k, 0) for k in (*SAMPLING_DROPS, *DROP_REASONS)},
            "shard_wall_s": round(seconds, 3),
        },
    }


def _split_summary(
    records: list[ShardRecord],
) -> tuple[dict[str, list[str]], dict[str, dict[str, int]]]:
    """The manifest's "splits" (sorted scene ids per split) and "per_split" counts of records."""
    splits = {s: sorted(r.scene_id for r in records if r.split == s) for s in SPLITS}
    per_split = {s: {"scenes": 0, "samples": 0} for s in SPLITS}
    for r in records:
        per_split[r.split]["scenes"] += 1
        per_split[r.split]["samples"] += r.samples
    return splits, per_split


def generate_dataset(
    directory: str | Path,
    config: DatasetConfig,
    *,
    workers: int = 1,
    scene_files: str | Path | None = None,
    executor: Executor | None = None,
    on_shard: Callable[[ShardRecord, bool], None] | None = None,
) -> dict[str, Any]:
    """Generate (or resume) the run's shards in ``directory`` and write its manifest.

    Finished shards that verify are kept; others are regenerated. ``on_shard(record, reused)`` is
    called as each shard is ready (progress). ``executor`` overrides the worker pool (benchmarks
    warm one up). Returns the manifest."""
    directory = Path(directory)
    scene_files = Path(scene_files) if scene_files is not None else None
    reserved = reserved_seed_error(config, scene_files)
    if reserved is not None:
        raise DatasetError(reserved)
    sources = scene_sources(config, scene_files)  # bad scene files fail before DIR is made
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise DatasetError(
            f"{directory}: cannot make the dataset directory: {error.strerror}"
        ) from None
    _check_existing_manifest(directory, config)
    todo = []
    for source in sources:
        record = finished_record(directory, source, config)
        if record is None:
            todo.append(source)
        elif on_shard:
            on_shard(record, True)
    if todo:
        logger.info(
            "generating %d shard(s), %d already finished", len(todo), len(sources) - len(todo)
        )
    version = code_version()
    last_write = time.monotonic()

    def finished(record: ShardRecord) -> None:
        # Resuming needs only the shard records; the manifest is refreshed now and then so that
        # observers see progress, and written in full at the end.
        nonlocal last_write
        if time.monotonic() - last_write > MANIFEST_INTERVAL_S:
            write_manifest(directory, build_manifest(directory, config, scene_files, version))
            last_write = time.monotonic()
        if on_shard:
            on_shard(record, False)

    if workers <= 1 and executor is None:
        for source in todo:
            finished(generate_shard(directory, source, config))
    elif todo:
        pool = executor or ProcessPoolExecutor(
            workers, mp_context=get_context("spawn"), initializer=_worker_init
        )
        try:
            futures = [pool.submit(_generate_shard_task, str(directory), s, config) for s in todo]
            for future in as_completed(futures):
                finished(future.result())
        finally:
            if executor is None:
                pool.shutdown(cancel_futures=True)
    manifest = build_manifest(directory, config, scene_files, version)
    write_manifest(directory, manifest)
    return manifest


def _check_existing_manifest(directory: Path, config: DatasetConfig) -> None:
    path = directory / MANIFEST_FILE
    if not path.is_file():
        return
    try:
        existing = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as error:
        raise DatasetError(
            f"{path}: unreadable ({error}); remove it or use a new --out directory"
        ) from None
    if existing.get("config") != config.content():
        raise DatasetError(
            f"{path}: this directory holds a dataset generated with a different config; "
            "resume with the same options or use a new --out directory"
        )


def code_version() -> str:
    """`git describe --always --dirty` of the source tree, else the package version."""
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(
            ["git", "describe", "--always", "--dirty", "--tags"],
            cwd=here,
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        )
        return out.stdout.strip()
    except (OSError, subprocess.SubprocessError):
        from importlib.metadata import PackageNotFoundError, version

        try:
            return f"trustnav-sim {version('trustnav-sim')}"
        except PackageNotFoundError:
            return "unknown"


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _jsonable(value: Any) -> Any:
    if isinstance(value, tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    return value


def merge_datasets(directory: str | Path, sources: list[str | Path]) -> dict[str, Any]:
    """Make ``directory`` one dataset of the shards and scenes of ``sources``, by symbolic links.

    Training on several generated sets at once (glass rooms from one, mirrors from another) needs
    no copy: each source shard is linked as shards/<k>-<its name> (k: the source's position), each
    scene file as scenes/<scene id>.json, and the manifest lists every shard with its source's
    record (size and sha256, so readers verify the linked file as usual) and split. The sources
    must agree on resolution, horizon, waypoint spacing and material names, and their scene ids
    must differ (the same set twice would count its samples twice). ``directory`` must not exist
    yet or be empty. Returns the manifest; raises DatasetError naming what does not fit."""
    directory = Path(directory)
    if len(sources) < 2:
        raise DatasetError(f"merge needs at least two source datasets, got {len(sources)}")
    if directory.exists() and (not directory.is_dir() or any(directory.iterdir())):
        raise DatasetError(f"{directory}: exists and is not an empty directory")
    paths = [Path(s).resolve() for s in sources]
    manifests = [read_manifest(p) for p in paths]
    first = manifests[0]
    for path, manifest in zip(paths[1:], manifests[1:], strict=True):
        for name in ("resolution", "horizon", "dt_s", "material_names"):
            if getattr(manifest, name) != getattr(first, name):
                raise DatasetError(
                    f"{path}: {name} {getattr(manifest, name)!r} differs from {paths[0]}'s "
                    f"{getattr(first, name)!r}"
                )
    owner: dict[str, Path] = {}
    for path, manifest in zip(paths, manifests, strict=True):
        for record in manifest.shards:
            if record.scene_id in owner:
                raise DatasetError(
                    f"scene {record.scene_id!r} is in both {owner[record.scene_id]} and {path}"
                )
            owner[record.scene_id] = path
    (directory / SHARDS_DIR).mkdir(parents=True, exist_ok=True)
    (directory / SCENES_DIR).mkdir(exist_ok=True)
    records: list[ShardRecord] = []
    for k, (path, manifest) in enumerate(zip(paths, manifests, strict=True)):
        for record in manifest.shards:
            name = f"{k}-{Path(record.file).name}"
            (directory / SHARDS_DIR / name).symlink_to(path / record.file)
            scene = path / SCENES_DIR / f"{record.scene_id}.json"
            if scene.is_file():
                (directory / SCENES_DIR / scene.name).symlink_to(scene)
            records.append(
                ShardRecord(
                    f"{SHARDS_DIR}/{name}",
                    record.scene_id,
                    len(records),
                    record.split,
                    record.samples,
                    record.bytes,
                    record.sha256,
                    dict(record.dropped),
                )
            )
    splits, per_split = _split_summary(records)
    manifest = {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "code_version": code_version(),
        "created_unix_s": time.time(),
        "resolution": list(first.resolution),
        "horizon": first.horizon,
        "dt_s": first.dt_s,
        "frames": first.raw.get("frames"),
        "material_names": {str(k): v for k, v in first.material_names.items()},
        "config": {"merged_from": [str(p) for p in paths]},
        "sources": [
            {
                "directory": str(path),
                "config": manifest.raw.get("config"),
                "code_version": manifest.raw.get("code_version"),
                "samples": sum(r.samples for r in manifest.shards),
            }
            for path, manifest in zip(paths, manifests, strict=True)
        ],
        "scene_files": None,
        "splits": splits,
        "shards": [r.to_json() for r in records],
        "counts": {
            "scenes": len(records),
            "samples": sum(r.samples for r in records),
            "per_split": per_split,
        },
    }
    write_manifest(directory, manifest)
    return manifest
