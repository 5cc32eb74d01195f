"""A run of many flights: pairs sampled once, jobs fanned out, every finished flight on disk.

The run folder holds ``run.json`` (what was asked), ``pairs.jsonl`` (the flights' start/goal
pairs, sampled once) and ``flights.jsonl`` (one row per finished job, appended and flushed as it
finishes). ``--resume`` reads both and flies only what is missing, so a killed run, a killed
worker or a longer run loses nothing already flown.
"""

from __future__ import annotations

import json
import logging
import multiprocessing
import os
from collections.abc import Callable, Iterable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict, dataclass, field
from pathlib import Path

from trustnav_eval.flights.loop import FlightSettings, Latency
from trustnav_eval.flights.suites import (
    FlightSpec,
    LayoutSource,
    SuiteError,
    file_layouts,
    layout_pairs,
    layouts,
    tuned_layouts,
)
from trustnav_eval.flights.worker import Job, Worker, limit_threads

logger = logging.getLogger(__name__)

RUN_FILE = "run.json"
PAIRS_FILE = "pairs.jsonl"
FLIGHTS_FILE = "flights.jsonl"
#: a job whose worker died is flown again this many times before it is recorded as failed
RETRIES = 2


class RunError(ValueError):
    """The run cannot start or go on (bad arguments, a folder holding another run)."""


@dataclass(frozen=True)
class RunConfig:
    """What a run flies. Everything here decides the flights; workers and ray only how fast."""

    out: Path
    suite: str = "heldout"
    scene_files: Path | None = None
    flights: int = 20
    seed: int = 0
    pairs_per_scene: int = 4
    methods: tuple[str, ...] = ("ours",)
    ablations: tuple[str, ...] = ()
    baseline_flights: int | None = None  # methods other than ours on the first N flights only
    ablation_flights: int | None = None  # ablations on the first N flights only
    timeout_s: float | None = None  # None: auto_timeout of each flight's expert time
    latency: Latency = field(default_factory=Latency)
    workers: int = 2
    ray_address: str | None = None
    reliability_checkpoint: str | None = None

    def recorded(self) -> dict:
        """What run.json holds and --resume compares (workers and ray excluded)."""
        data = asdict(self)
        for key in ("out", "workers", "ray_address"):
            data.pop(key)
        data["scene_files"] = str(self.scene_files) if self.scene_files else None
        # A run's flights come from one code: --resume refuses another.
        data["code"] = code_fingerprint()
        return json.loads(json.dumps(data))

    def settings(self) -> FlightSettings:
        return FlightSettings(timeout_s=self.timeout_s, latency=self.latency)


#: the packages whose code and shipped models decide a flight
_PACKAGES = (
    "trustnav",
    "trustnav_schemas",
    "trustnav_bus",
    "trustnav_sim",
    "trustnav_reliability",
    "trustnav_mapping",
    "trustnav_planner",
    "trustnav_gateway",
    "trustnav_eval",
)


def code_fingerprint() -> str:
    """sha256 (16 hex digits) of every Python file, scene, model card and checkpoint of the
    packages a flight runs: equal exactly when the flights would be (docs do not count)."""
    import hashlib
    import importlib

    digest = hashlib.sha256()
    for name in _PACKAGES:
        root = Path(importlib.import_module(name).__file__).parent
        files = [
            f
            for f in sorted(root.rglob("*"))
            if f.suffix in (".py", ".json", ".safetensors") and "__pycache__" not in f.parts
        ]
        for f in files:
            digest.update(f"{name}/{f.relative_to(root)}".encode())
            digest.update(f.read_bytes())
    return digest.hexdigest()[:16]


def suite_layouts(config: RunConfig) -> list[LayoutSource]:
    """The layouts the run's flights are drawn from (enough of them for config.flights)."""
    if config.scene_files is not None:
        return file_layouts(config.scene_files)
    if config.suite == "tuned":
        return tuned_layouts()
    if config.suite in ("heldout", "val"):
        per = max(1, config.pairs_per_scene)
        return layouts(config.suite, -(-config.flights // per), config.seed)
    raise SuiteError(
        f"unknown suite {config.suite!r}; known: heldout, val, tuned (or --scene-files)"
    )


def _pairs_task(layout: LayoutSource, suite: str, pairs: int, seed: int) -> list[dict]:
    return [s.to_json() for s in layout_pairs(layout, suite, pairs, seed)]


def _append(path: Path, rows: Iterable[dict]) -> None:
    with path.open("a") as f:
        for row in rows:
            f.write(json.dumps(row) + "\n")
        f.flush()
        os.fsync(f.fileno())


def _read_jsonl(path: Path) -> list[dict]:
    """Rows of a JSONL file; a last line cut off by a kill is dropped (it is flown again)."""
    if not path.is_file():
        return []
    rows = []
    for number, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            logger.warning("%s line %d is cut off: flown again", path, number)
    return rows


def _pool(workers: int, initializer=None, initargs=()) -> ProcessPoolExecutor:
    # spawn: workers start clean (no zenoh, torch or open3d state forked from the parent)
    return ProcessPoolExecutor(
        workers,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=initializer,
        initargs=initargs,
    )


def prepare(config: RunConfig, resume: bool) -> None:
    """Check the run folder: a new run needs an empty one, --resume the same run's."""
    out = config.out
    if out.exists() and not out.is_dir():
        raise RunError(f"--out {out}: not a directory")
    run_file = out / RUN_FILE
    if run_file.is_file():
        recorded = json.loads(run_file.read_text())
        if not resume:
            raise RunError(
                f"{out} already holds a run ({FLIGHTS_FILE}): pass --resume to go on with it, "
                "or choose another --out"
            )
        # A longer run or more methods extend it; anything else would mix different flights.
        mine = config.recorded()
        fixed = ("code", "suite", "scene_files", "seed", "pairs_per_scene", "timeout_s", "latency")
        changed = [k for k in fixed if recorded.get(k) != mine.get(k)]
        if changed:
            raise RunError(
                f"{out} holds a run with other {', '.join(changed)} "
                f"({', '.join(f'{k}={recorded.get(k)!r}' for k in changed)}): --resume goes on "
                "with the same flights only; choose another --out"
            )
    elif resume and out.exists() and any(out.iterdir()):
        raise RunError(f"{out} holds no run to resume ({RUN_FILE} missing)")
    out.mkdir(parents=True, exist_ok=True)
    # On --resume the fixed fields are equal; more flights, methods or ablations extend the run.
    run_file.write_text(json.dumps(config.recorded(), indent=2) + "\n")


def check_inputs(config: RunConfig) -> None:
    """Every checkpoint the run's methods need loads (RunError naming the file that does not)
    before any flight starts."""
    from trustnav_eval.flights.methods import method
    from trustnav_eval.flights.worker import SHIPPED_CHECKPOINTS
    from trustnav_planner.checkpoint import CheckpointError as PlannerCheckpointError
    from trustnav_planner.checkpoint import load_checkpoint
    from trustnav_reliability.checkpoint import CheckpointError, load_student

    chosen = [method(name) for name in config.methods]
    if config.ablations:
        chosen.append(method("ours"))
    if any(m.reliability for m in chosen):
        try:
            load_student(config.reliability_checkpoint) if config.reliability_checkpoint else None
        except (CheckpointError, OSError) as error:
            raise RunError(f"--reliability-ckpt: {error}") from None
    for variant in sorted({m.checkpoint for m in chosen if m.checkpoint}):
        try:
            load_checkpoint(SHIPPED_CHECKPOINTS / variant)
        except PlannerCheckpointError as error:
            raise RunError(f"planner checkpoint '{variant}': {error}") from None


def flight_specs(config: RunConfig, progress: Callable[[str, int, int], None]) -> list[FlightSpec]:
    """The run's flights, in order: pairs from pairs.jsonl, the missing layouts sampled now."""
    path = config.out / PAIRS_FILE
    known: dict[str, list[FlightSpec]] = {}
    for row in _read_jsonl(path):
        spec = FlightSpec.from_json(row)
        known.setdefault(spec.layout.layout_id, []).append(spec)
    wanted = suite_layouts(config)
    missing = [layout for layout in wanted if layout.layout_id not in known]
    suite = "scene-files" if config.scene_files else config.suite
    if missing:
        progress("sampling pairs", 0, len(missing))
        args = (suite, config.pairs_per_scene, config.seed)
        if config.workers <= 1 or len(missing) == 1:
            results = ((layout, _pairs_task(layout, *args)) for layout in missing)
            for done, (layout, specs) in enumerate(results, 1):
                _store_layout(path, known, layout, specs)
                progress("sampling pairs", done, len(missing))
        else:
            with _pool(min(config.workers, len(missing)), limit_threads) as pool:
                futures = {pool.submit(_pairs_task, layout, *args): layout for layout in missing}
                for done, future in enumerate(_as_done(futures), 1):
                    _store_layout(path, known, futures[future], future.result())
                    progress("sampling pairs", done, len(missing))
    specs = [s for layout in wanted for s in known.get(layout.layout_id, [])]
    return specs[: config.flights]


def _store_layout(path: Path, known: dict, layout: LayoutSource, specs: list[dict]) -> None:
    known[layout.layout_id] = [FlightSpec.from_json(s) for s in specs]
    if not specs:
        logger.warning("%s: no start/goal pair found", layout.layout_id)
    _append(path, specs)


def _as_done(futures):
    pending = set(futures)
    while pending:
        finished, pending = wait(pending, return_when=FIRST_COMPLETED)
        yield from finished


def jobs_for(config: RunConfig, specs: list[FlightSpec]) -> list[Job]:
    """The run's jobs in the order they are flown: ours on every flight first, then flight by
    flight every other method and every ablation, so a run stopped early still compares them
    on the same first flights."""
    others = [name for name in config.methods if name != "ours"]
    jobs = [Job(spec, "ours") for spec in specs] if "ours" in config.methods else []
    baseline_n = config.baseline_flights or len(specs)
    ablation_n = config.ablation_flights or len(specs)
    for i, spec in enumerate(specs):
        if i < baseline_n:
            jobs += [Job(spec, name) for name in others]
        if i < ablation_n:
            jobs += [Job(spec, "ours", ablation) for ablation in config.ablations]
    return jobs


_WORKER: Worker | None = None


def _init_worker(reliability_checkpoint: str | None) -> None:
    global _WORKER
    limit_threads()
    logging.getLogger("trustnav_gateway").setLevel(logging.ERROR)
    logging.getLogger("trustnav_sim").setLevel(logging.ERROR)
    _WORKER = Worker(reliability_checkpoint)


def _fly_task(job: Job, settings: FlightSettings) -> dict:
    if _WORKER is None:
        _init_worker(None)
    return _WORKER.fly(job, settings)


def fly_all(
    config: RunConfig, jobs: list[Job], progress: Callable[[str, int, int], None]
) -> list[dict]:
    """Fly the jobs not yet in flights.jsonl; returns every row of the run's jobs."""
    path = config.out / FLIGHTS_FILE
    wanted = {j.key for j in jobs}
    rows = [r for r in _read_jsonl(path) if _key(r) in wanted and not r.get("worker_died")]
    done = {_key(r) for r in rows}
    todo = [j for j in jobs if j.key not in done]
    progress("flying", len(done), len(jobs))
    if not todo:
        return rows
    settings = config.settings()
    if config.ray_address:
        from trustnav_eval.flights.ray_pool import fly_on_ray

        finished = fly_on_ray(config, todo, settings)
    else:
        finished = _fly_local(config, todo, settings)
    for row in finished:
        _append(path, [row])
        rows.append(row)
        progress("flying", len(rows), len(jobs))
    return rows


def _key(row: dict) -> tuple[str, str, str]:
    return (row["flight_id"], row["method"], row.get("ablation", ""))


def _fly_local(config: RunConfig, todo: list[Job], settings: FlightSettings):
    """Rows of the jobs, flown on a local pool as they finish. A worker that dies breaks the
    pool: a new pool takes every job not finished (one still queued cannot be told from the
    one that was running), and a job caught in more than RETRIES broken pools is recorded as
    failed."""
    broken_pools: dict[tuple, int] = {}
    queue = list(todo)
    while queue:
        pool = _pool(max(1, config.workers), _init_worker, (config.reliability_checkpoint,))
        futures = {pool.submit(_fly_task, job, settings): job for job in queue}
        queue = []
        finished: set = set()
        broken = False
        try:
            for future in _as_done(futures):
                try:
                    row = future.result()
                except BrokenProcessPool:
                    broken = True
                    break
                finished.add(future)
                yield row
        finally:
            pool.shutdown(wait=not broken, cancel_futures=True)
        if not broken:
            continue
        for future, job in futures.items():
            if future in finished:
                continue
            if future.done() and not future.cancelled() and future.exception() is None:
                yield future.result()
                continue
            broken_pools[job.key] = broken_pools.get(job.key, 0) + 1
            if broken_pools[job.key] > RETRIES:
                yield _died(job)
            else:
                queue.append(job)
        logger.warning("a worker died: %d job(s) go to a new pool", len(queue))


def _died(job: Job) -> dict:
    return {
        **job.row(),
        "error": f"its worker died {RETRIES + 1} times (killed, or out of memory)",
        "worker_died": True,
    }
