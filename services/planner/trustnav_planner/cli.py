"""Command-line entry points: `trustnav train|bench|service planner` (`trustnav eval planner` is
the evaluation harness's, trustnav_eval).

Imports fast (no torch or diffusers at module level); each command imports what it needs.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Annotated, Any

import typer

logger = logging.getLogger(__name__)


def _fail(message: str) -> typer.Exit:
    """Print ``error: message`` as one line on stderr; the Exit (status 2) to raise."""
    typer.echo(f"error: {message}", err=True)
    return typer.Exit(2)


def _read_json_object(path: Path, what: str) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise _fail(f"{what} {path}: cannot read JSON ({exc})") from None
    if not isinstance(data, dict):
        raise _fail(f"{what} {path}: expected a JSON object")
    return data


def train(
    data: Annotated[
        Path, typer.Option("--data", help="trustnav dataset directory (manifest.json, shards/).")
    ],
    out: Annotated[
        Path,
        typer.Option("--out", help="Checkpoint directory to write (resumed if it holds a run)."),
    ],
    representation: Annotated[
        str,
        typer.Option(
            "--representation", help="Trajectory representation: 'ego' (absolute) or 'delta'."
        ),
    ] = "ego",
    no_reliability: Annotated[
        bool,
        typer.Option(
            "--no-reliability", help="No F_S cross-attention (the ablation); L_safe stays."
        ),
    ] = False,
    visual_only: Annotated[
        bool,
        typer.Option(
            "--visual-only", help="NoMaD-like baseline: image tokens only, no F_S and no L_safe."
        ),
    ] = False,
    features: Annotated[
        Path | None,
        typer.Option(
            "--features",
            help="Directory of precomputed student features <split>.npz ('image_tokens' (N, N_I, C_I), "
            "optional 'reliability_tokens'); default DATA/features.",
        ),
    ] = None,
    config: Annotated[
        Path | None,
        typer.Option(
            "--config",
            help="JSON object of TrainConfig fields (steps, lr, lambdas, denoiser, ...).",
        ),
    ] = None,
    steps: Annotated[
        int | None, typer.Option("--steps", min=1, help="Optimiser steps (overrides config).")
    ] = None,
    batch_size: Annotated[
        int | None, typer.Option("--batch-size", min=1, help="Batch size per process.")
    ] = None,
    device: Annotated[
        str | None, typer.Option("--device", help="torch device, e.g. cpu or cuda.")
    ] = None,
    threads: Annotated[int, typer.Option("--threads", min=1, help="torch intra-op threads.")] = 1,
    resume: Annotated[
        bool, typer.Option("--resume/--no-resume", help="Continue a run found in OUT.")
    ] = True,
    verbose: Annotated[bool, typer.Option("--verbose", "-v", help="Debug logging.")] = False,
) -> None:
    """Train the planner's denoiser (DDPM loss + smoothness, origin, speed and L_safe terms) and write
    safetensors weights and a JSON model card to OUT. Runs unchanged under torchrun."""
    from trustnav_bus import setup_logging

    setup_logging(verbose)
    if no_reliability and visual_only:
        raise _fail("--no-reliability and --visual-only are different variants; pick one")
    fields = _read_json_object(config, "config") if config is not None else {}  # before torch
    import torch

    from trustnav_planner.train import TrainConfig
    from trustnav_planner.train import train as run_train
    from trustnav_schemas.dataset import DatasetError

    torch.set_num_threads(threads)
    torch.set_flush_denormal(True)
    fields.update(representation=representation)
    fields["variant"] = (
        "visual-only" if visual_only else "no-reliability" if no_reliability else "full"
    )
    for name, value in (("steps", steps), ("batch_size", batch_size), ("device", device)):
        if value is not None:
            fields[name] = value
    try:
        train_config = TrainConfig.from_dict(fields)
    except ValueError as exc:
        raise _fail(
            f"{exc}" + (f" (in --config {config} or the flags)" if config else "")
        ) from None
    try:
        result = run_train(train_config, data, out, features_dir=features, resume=resume)
    except (DatasetError, FileNotFoundError, ValueError) as exc:
        raise _fail(str(exc)) from None
    typer.echo(
        json.dumps(
            {
                "out": str(result.out_dir),
                "steps": result.steps,
                "train_loss": result.train_loss,
                "val_loss": result.val_loss,
            }
        )
    )


def bench(
    checkpoint: Annotated[
        Path | None,
        typer.Option(
            "--checkpoint",
            help="Planner checkpoint directory; default an untrained default-size model.",
        ),
    ] = None,
    k: Annotated[int, typer.Option("--k", min=1, help="Candidates per plan.")] = 16,
    steps: Annotated[
        int, typer.Option("--steps", min=1, help="Guided DDIM steps of a default plan.")
    ] = 7,
    fast_steps: Annotated[
        int, typer.Option("--fast-steps", min=1, help="Steps of a warm-started replan.")
    ] = 4,
    repeats: Annotated[int, typer.Option("--repeats", min=2, help="Timed plans per setting.")] = 20,
    threads: Annotated[int, typer.Option("--threads", min=1, help="torch intra-op threads.")] = 1,
    backend: Annotated[
        str,
        typer.Option(
            "--backend",
            help="What runs the denoiser: onnx (ONNX Runtime, the default), trace (TorchScript) "
            "or eager.",
        ),
    ] = "onnx",
    quality_data: Annotated[
        Path | None,
        typer.Option(
            "--quality-data",
            help="Dataset directory: also measure what the fast setting costs in quality on its "
            "test split (needs --checkpoint; table on stderr).",
        ),
    ] = None,
    features: Annotated[
        Path | None,
        typer.Option(
            "--features", help="Features directory for --quality-data (default DATA/features)."
        ),
    ] = None,
    quality_samples: Annotated[
        int, typer.Option("--quality-samples", min=1, help="Samples for --quality-data.")
    ] = 20,
    as_json: Annotated[
        bool, typer.Option("--json", help="Print one JSON object on stdout.")
    ] = False,
) -> None:
    """Plan latency for K candidates with guidance: from noise at the default steps and warm-started
    at the fast steps (median, p95), and peak memory. The quality cost of the fast setting (mean
    chosen-candidate costs on the benchmark scene) goes to stderr."""
    from trustnav_bus import setup_logging

    setup_logging()
    from trustnav_planner.bench import SimulatorMissing, run_bench, simulator_truth
    from trustnav_planner.checkpoint import CheckpointError
    from trustnav_planner.sampler import BACKENDS

    if backend not in BACKENDS:
        raise _fail(f"--backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if quality_data is not None:
        if checkpoint is None:
            raise _fail("--quality-data needs a trained --checkpoint")
        try:
            simulator_truth()  # before the latency runs, not after them
        except SimulatorMissing as exc:
            raise _fail(str(exc)) from None
        _check_quality_data(quality_data, features)
    try:
        result = run_bench(
            checkpoint,
            k=k,
            steps=steps,
            fast_steps=fast_steps,
            repeats=repeats,
            threads=threads,
            backend=backend,
        )
    except CheckpointError as exc:  # loaded first, before any timing
        raise _fail(str(exc)) from None
    logger.info(
        "denoiser parameters: %d, threads: %d, backend: %s, CPU time per default plan: p50 %.1f ms",
        result.parameters,
        threads,
        backend,
        sorted(result.default_cpu_ms)[len(result.default_cpu_ms) // 2],
    )
    for name, costs in result.quality.items():
        logger.info(
            "%s plans, mean chosen costs: %s",
            name,
            ", ".join(f"{t} {v:.3f}" for t, v in costs.items()),
        )
    if quality_data is not None:
        from trustnav_planner.bench import fast_sampling_quality

        quality = fast_sampling_quality(
            checkpoint,
            quality_data,
            features,
            n_samples=quality_samples,
            k=k,
            steps=steps,
            fast_steps=fast_steps,
            threads=threads,
        )
        for name, metrics in quality.items():
            logger.info(
                "quality %-9s %s", name, ", ".join(f"{m} {v:.3f}" for m, v in metrics.items())
            )
    report = result.to_json()
    if as_json:
        typer.echo(json.dumps(report))
        return
    for name, stats in report["plan_ms"].items():
        typer.echo(
            f"{name} ({report['steps'][name]} steps, K={k}): p50 {stats['p50']:.1f} ms, p95 {stats['p95']:.1f} ms"
        )
    typer.echo(f"peak RSS {report['peak_rss_mb']:.0f} MB")


def _check_quality_data(data: Path, features: Path | None) -> None:
    """--quality-data's dataset and test features, checked before any latency run."""
    from trustnav_schemas.dataset import DatasetError, open_dataset

    try:
        open_dataset(data, "test", verify="fast")
    except DatasetError as exc:
        raise _fail(f"--quality-data: {exc}") from None
    tokens = (features if features is not None else data / "features") / "test.npz"
    if not tokens.is_file():
        raise _fail(
            f"--quality-data: no features at {tokens} (`trustnav reliability features` writes them)"
        )


def service(
    config: Annotated[
        Path | None,
        typer.Option(
            "--config",
            help="JSON/TOML settings file with the fields of PlannerSettings: checkpoint, replan_hz, a "
            "'planner' table (max_subgoal_m, stale_*_s, esdf_nan, sampler {...}) and a 'bus' table.",
        ),
    ] = None,
    checkpoint: Annotated[
        Path | None, typer.Option("--checkpoint", help="Planner checkpoint directory.")
    ] = None,
    namespace: Annotated[
        list[str] | None,
        typer.Option("--namespace", "-n", help="Vehicle namespace to plan for (repeatable)."),
    ] = None,
    verbose: Annotated[bool, typer.Option("--verbose", "-v", help="Debug logging.")] = False,
) -> None:
    """Plan towards planner/goal from vehicle/state, mapping/esdf and reliability/map: publishes
    planner/trajectory at the replan rate and on each new goal, and answers planner/plan."""
    from trustnav_bus import SettingsError, setup_logging
    from trustnav_planner.checkpoint import CheckpointError
    from trustnav_planner.service import PlannerSettings, run

    setup_logging(verbose)
    try:
        settings = PlannerSettings.load(
            config, checkpoint=checkpoint, bus={"namespaces": namespace or None}
        )
    except SettingsError as error:
        raise _fail(str(error)) from None
    try:
        run(settings)
    except CheckpointError as error:
        raise _fail(str(error)) from None


def main() -> None:
    """`python -m trustnav_planner.cli` for tests and containers (the root CLI is `trustnav`)."""
    app = typer.Typer(add_completion=False, help="trustnav planner commands")
    app.command("train")(train)
    app.command("bench")(bench)
    app.command("service")(service)
    app()


if __name__ == "__main__":
    main()
