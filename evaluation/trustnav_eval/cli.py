"""`trustnav eval flights` and `trustnav bench flights`: closed-loop flights in simulated time."""

from __future__ import annotations

import json
import logging
import shlex
import sys
import time
from pathlib import Path
from typing import Annotated

import typer

logger = logging.getLogger(__name__)


def _fail(message: str) -> typer.Exit:
    typer.echo(f"error: {message}", err=True)
    return typer.Exit(2)


def _list_ablations() -> None:
    from trustnav_eval.flights.methods import ABLATION_GROUPS, ABLATIONS, METHODS

    typer.echo("Methods (--method):")
    for m in METHODS.values():
        typer.echo(f"  {m.name:24} {m.description}")
    typer.echo("\nRules that can be switched off (--ablate NAME, or --ablate group:GROUP):")
    for group, names in ABLATION_GROUPS.items():
        typer.echo(f"  group:{group}")
        for name in names:
            typer.echo(f"    {name:22} {ABLATIONS[name].rule}")


def _progress():
    """A progress bar with an ETA per phase, as a callback (phase, done, total)."""
    from trustnav_bus.progress import progress_bar

    bar = progress_bar()
    tasks: dict[str, int] = {}

    def update(phase: str, done: int, total: int) -> None:
        if phase not in tasks:
            tasks[phase] = bar.add_task(phase, total=total)
        bar.update(tasks[phase], completed=done, total=total)

    return bar, update


def flights(
    suite: Annotated[
        str,
        typer.Option(
            "--suite",
            help="heldout (the test families, reserved seeds: measure once per release), val "
            "(the same families, validation seeds: tune here) or tuned (the hand-written scenes "
            "and the demo hall, each with its own start and goal).",
        ),
    ] = "heldout",
    scene_files: Annotated[
        Path | None,
        typer.Option(
            "--scene-files",
            help="Fly these scene JSONs instead of a suite; a file without start/goal gets "
            "--pairs-per-scene sampled pairs.",
        ),
    ] = None,
    n_flights: Annotated[
        int, typer.Option("--flights", min=1, help="Start/goal pairs to draw from the suite.")
    ] = 20,
    seed: Annotated[
        int, typer.Option("--seed", help="Which layouts and pairs; the same seed repeats a run.")
    ] = 0,
    pairs_per_scene: Annotated[
        int, typer.Option("--pairs-per-scene", min=1, help="Pairs per generated layout.")
    ] = 4,
    methods: Annotated[
        list[str] | None,
        typer.Option(
            "--method", help="Method to fly (repeatable; default ours). See --list-ablations."
        ),
    ] = None,
    ablate: Annotated[
        list[str] | None,
        typer.Option(
            "--ablate",
            help="Also fly ours with this rule switched off (repeatable; NAME or group:GROUP).",
        ),
    ] = None,
    list_ablations: Annotated[
        bool, typer.Option("--list-ablations", help="Print the methods and rules, and exit.")
    ] = False,
    baseline_flights: Annotated[
        int | None,
        typer.Option(
            "--baseline-flights", min=1, help="Methods other than ours on the first N only."
        ),
    ] = None,
    ablation_flights: Annotated[
        int | None,
        typer.Option("--ablation-flights", min=1, help="Ablations on the first N flights only."),
    ] = None,
    timeout: Annotated[
        float | None,
        typer.Option(
            "--timeout",
            min=5.0,
            help="[s] from the goal to give up (default: 4x the expert's time, at least 30 s).",
        ),
    ] = None,
    latency: Annotated[
        str,
        typer.Option(
            "--latency",
            help="model: each stage's compute takes its modelled p50 (deterministic); measured: "
            "each call's own wall time (varies with the machine).",
        ),
    ] = "model",
    out: Annotated[
        Path | None,
        typer.Option("--out", help="Run folder (default runs/flights-<suite>-<time>)."),
    ] = None,
    workers: Annotated[int, typer.Option("--workers", min=1, help="Local worker processes.")] = 2,
    ray_address: Annotated[
        str | None,
        typer.Option(
            "--ray", help="Fan out over this Ray cluster ('auto', an address, or 'local')."
        ),
    ] = None,
    resume: Annotated[
        bool, typer.Option("--resume", help="Go on with the run in --out: fly what is missing.")
    ] = False,
    report_only: Annotated[
        bool,
        typer.Option(
            "--report",
            help="Only write the reports of the run in --out from the flights it has (a run "
            "stopped early, or flown by older code), flying nothing.",
        ),
    ] = False,
    only: Annotated[
        str | None,
        typer.Option(
            "--only",
            help="Re-fly one flight of the run in --out (FLIGHT_ID; the first --method, and "
            "the first --ablate if given) and write its MCAP beside it.",
        ),
    ] = None,
    reliability_ckpt: Annotated[
        Path | None, typer.Option("--reliability-ckpt", help="Student checkpoint directory.")
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print flights.json on stdout.")] = False,
    verbose: Annotated[bool, typer.Option("--verbose", "-v", help="Debug logging.")] = False,
) -> None:
    """Fly many closed-loop flights, each reproducible: the services' cores (sim camera,
    reliability, mapping, planner, the gateway's supervisor and setpoints, the simulated Copter)
    composed in simulated time, with baselines and ablations on the same start/goal pairs.

    Writes DIR/flights.jsonl (streamed), flights.csv, flights.json, report.md and failures.png.
    Example: trustnav eval flights --suite val --flights 40 --method ours --method
    classical-depth --ablate group:supervisor --out runs/val40"""
    from trustnav_bus import setup_logging
    from trustnav_eval.flights.loop import Latency
    from trustnav_eval.flights.methods import UnknownName, method, resolve_ablation
    from trustnav_eval.flights.runner import RunConfig, RunError
    from trustnav_eval.flights.suites import SUITES, SuiteError

    setup_logging(verbose, default_level=logging.WARNING)
    if list_ablations:
        _list_ablations()
        return
    if scene_files is None and suite not in SUITES:
        raise _fail(f"unknown suite {suite!r}; known: {', '.join(SUITES)} (or --scene-files DIR)")
    if latency not in ("model", "measured"):
        raise _fail(f"--latency must be model or measured, got {latency!r}")
    methods = list(dict.fromkeys(methods or ["ours"]))
    ablations = list(dict.fromkeys(ablate or []))
    try:
        for name in methods:
            method(name)
        for name in ablations:
            resolve_ablation(name)
    except UnknownName as error:
        raise _fail(str(error)) from None
    if out is None:
        if resume or only or report_only:
            raise _fail("--resume, --only and --report need --out: the run folder to go on with")
        out = Path("runs") / f"flights-{suite}-{time.strftime('%Y%m%d-%H%M%S')}"
    if out.exists() and not out.is_dir():
        raise _fail(f"--out {out}: not a directory")
    config = RunConfig(
        out=out,
        suite="scene-files" if scene_files else suite,
        scene_files=scene_files,
        flights=n_flights,
        seed=seed,
        pairs_per_scene=pairs_per_scene,
        methods=tuple(methods),
        ablations=tuple(ablations),
        baseline_flights=baseline_flights,
        ablation_flights=ablation_flights,
        timeout_s=timeout,
        latency=Latency(measured=latency == "measured"),
        workers=workers,
        ray_address=ray_address,
        reliability_checkpoint=str(reliability_ckpt) if reliability_ckpt else None,
    )
    try:
        if only:
            _only(config, only, methods[0], ablations[0] if ablations else "")
            return
        result = _report(config, as_json) if report_only else _run(config, resume, as_json)
    except (RunError, SuiteError) as error:
        raise _fail(str(error)) from None
    if as_json:
        typer.echo(json.dumps(result, indent=2))


def _run(config, resume: bool, quiet: bool) -> dict:
    from trustnav_eval.flights import runner

    runner.check_inputs(config)
    runner.prepare(config, resume)
    bar, update = _progress()
    with bar:
        specs = runner.flight_specs(config, update)
        if len(specs) < config.flights:
            logger.warning(
                "the suite gave %d of the %d flights asked for", len(specs), config.flights
            )
        jobs = runner.jobs_for(config, specs)
        rows = runner.fly_all(config, jobs, update)
    return _write_reports(config, specs, rows, config.recorded(), quiet)


def _report(config, quiet: bool) -> dict:
    """--report: the outputs of the flights already in the run folder, flying nothing."""
    from trustnav_eval.flights import runner
    from trustnav_eval.flights.suites import FlightSpec

    run_file = config.out / runner.RUN_FILE
    if not run_file.is_file():
        raise runner.RunError(f"{config.out} holds no run ({runner.RUN_FILE} missing)")
    run = json.loads(run_file.read_text())
    # The run's rows: a --resume with fewer methods or ablations leaves the others' rows in
    # flights.jsonl, outside the run that run.json describes.
    methods, ablations = set(run.get("methods", [])), {"", *run.get("ablations", [])}
    rows, other = [], 0
    for row in runner._read_jsonl(config.out / runner.FLIGHTS_FILE):
        if row["method"] in methods and row.get("ablation", "") in ablations:
            rows.append(row)
        else:
            other += 1
    if other:
        logger.warning(
            "%d rows of %s are of methods or ablations no longer in its run: left out",
            other,
            config.out / runner.FLIGHTS_FILE,
        )
    specs = [FlightSpec.from_json(r) for r in runner._read_jsonl(config.out / runner.PAIRS_FILE)]
    return _write_reports(config, specs, rows, run, quiet)


def _write_reports(config, specs, rows: list[dict], run: dict, quiet: bool) -> dict:
    from trustnav_eval.flights import report

    failed_layouts = {r["layout"] for r in rows if not r.get("success")}
    scenes = {}
    for spec in specs:
        if spec.layout.layout_id in failed_layouts and spec.layout.layout_id not in scenes:
            scenes[spec.layout.layout_id] = spec.layout.load()
    command = "trustnav eval flights " + " ".join(shlex.quote(a) for a in sys.argv[3:])
    result = report.write_all(rows, config.out, run, command, scenes)
    if not quiet:
        typer.echo(
            f"{result['n_flights']} flights of ours: success {_rate(result, 'success')}, "
            f"contact {_rate(result, 'contact')}; report {config.out / 'report.md'}"
        )
    return result


def _rate(result: dict, name: str) -> str:
    rate, ci = result[f"{name}_rate"], result[f"{name}_ci95"]
    if rate is None:
        return "–"
    return f"{100 * rate:.1f} % [{100 * ci[0]:.1f}, {100 * ci[1]:.1f}]"


def _only(config, flight_id: str, method_name: str, ablation: str) -> None:
    """Re-fly one flight in this process, recording every message to an MCAP file."""
    from trustnav.recording.mcapfile import McapRecorder
    from trustnav_eval.flights import runner
    from trustnav_eval.flights.worker import Job, Worker, limit_threads
    from trustnav_schemas import codec, keys

    specs = {s.flight_id: s for s in runner.flight_specs(config, lambda *a: None)}
    if flight_id not in specs:
        known = ", ".join(sorted(specs)[:5])
        raise runner.RunError(
            f"no flight {flight_id!r} in {config.out} (its {len(specs)} flights begin: {known})"
        )
    limit_threads()
    stem = f"{flight_id}-{method_name}" + (f"-{ablation}" if ablation else "")
    path = config.out / f"{stem}.mcap"
    recorder = McapRecorder(path)
    streams = {
        "camera/rgbd": keys.CAMERA_RGBD,
        "reliability/map": keys.RELIABILITY_MAP,
        "mapping/esdf": keys.MAPPING_ESDF,
        "planner/goal": keys.PLANNER_GOAL,
        "planner/trajectory": keys.PLANNER_TRAJECTORY,
        "vehicle/state": keys.VEHICLE_STATE,
        "vehicle/safety": keys.VEHICLE_SAFETY,
    }

    def record(stream: str, message, stamp_ns: int) -> None:
        recorder.write(streams[stream].at("uav1").expr, codec.encode(message), stamp_ns)

    try:
        row = Worker(config.reliability_checkpoint).fly(
            Job(specs[flight_id], method_name, ablation), config.settings(), on_message=record
        )
    finally:
        recorder.close()
    if row.get("error"):
        raise runner.RunError(f"{flight_id}: {row['error']}")
    stored = [
        r
        for r in runner._read_jsonl(config.out / runner.FLIGHTS_FILE)
        if runner._key(r) == (flight_id, method_name, ablation)
    ]
    same = _outcome_differences(stored[0], row) if stored else None
    typer.echo(
        f"{flight_id} ({method_name}{' -' + ablation if ablation else ''}): "
        f"{'reached' if row['reached'] else 'NOT reached'}, "
        f"{'CONTACT' if row['contact'] else 'no contact'}, {row['time_s']:.1f} s, "
        f"min clearance {row['min_clearance_m']:.2f} m; MCAP {path}"
    )
    if same is not None:
        typer.echo(
            "identical to the run's row"
            if not same
            else f"differs from the run's row: {', '.join(same)}"
        )


def _outcome_differences(a: dict, b: dict) -> list[str]:
    from trustnav_eval.flights.metrics import OUTCOME_FIELDS

    return [f"{k} {a.get(k)} vs {b.get(k)}" for k in OUTCOME_FIELDS if a.get(k) != b.get(k)]


def bench_flights(
    n_flights: Annotated[int, typer.Option("--flights", min=1, help="Flights to fly.")] = 4,
    workers: Annotated[int, typer.Option("--workers", min=1, help="Worker processes.")] = 2,
    suite: Annotated[str, typer.Option("--suite", help="Suite to draw them from.")] = "val",
    as_json: Annotated[bool, typer.Option("--json", help="One JSON line on stdout.")] = False,
) -> None:
    """Throughput of `trustnav eval flights`: flights per hour on this machine, and per hour
    of flights 20 s long (the issue's yardstick), from a fresh run folder (pair sampling not
    counted)."""
    import platform
    import tempfile

    from trustnav_eval.flights import runner
    from trustnav_eval.flights.runner import RunConfig

    with tempfile.TemporaryDirectory(prefix="trustnav-bench-flights-") as tmp:
        config = RunConfig(out=Path(tmp), suite=suite, flights=n_flights, workers=workers)
        runner.prepare(config, False)
        specs = runner.flight_specs(config, lambda *a: None)
        jobs = runner.jobs_for(config, specs)
        started = time.perf_counter()
        rows = runner.fly_all(config, jobs, lambda *a: None)
        wall = time.perf_counter() - started
    flown = [r for r in rows if not r.get("error")]
    sim_s = sum(r["sim_s"] for r in flown)
    result = {
        "bench": "flights",
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "machine": f"{platform.node()} ({__import__('os').cpu_count()} CPUs)",
        "suite": suite,
        "workers": workers,
        "flights": len(flown),
        "errors": len(rows) - len(flown),
        "wall_s": round(wall, 1),
        "sim_s": round(sim_s, 1),
        "mean_flight_sim_s": round(sim_s / max(1, len(flown)), 1),
        "flights_per_hour": round(3600 * len(flown) / wall, 1),
        # the pool flies sim_s seconds of flight (takeoff included) in wall seconds
        "flights_per_hour_at_20s": round(3600 * sim_s / (20.0 * wall), 1),
        "wall_per_sim_s": round(wall * workers / max(sim_s, 1e-9), 2),
    }
    if as_json:
        typer.echo(json.dumps(result))
    else:
        for key, value in result.items():
            typer.echo(f"{key:24} {value}")
