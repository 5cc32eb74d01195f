"""Command-line entry points: `trustnav train|eval|bench|service reliability`.

Imports fast (no torch, transformers or cv2 at module level); the work happens in the modules
each command imports when it runs.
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
    data: Annotated[Path, typer.Option(help="Dataset directory (manifest.json, shards/).")],
    out: Annotated[Path, typer.Option(help="Checkpoint directory to write (or resume).")],
    teacher: Annotated[
        str,
        typer.Option(
            help="Reliability targets: 'material' (the dataset's stored simulator teacher maps) "
            "or 'vlm:PATH' (a local CLIPSeg checkpoint directory, AnyTraverse recipe)."
        ),
    ] = "material",
    feature_teacher: Annotated[
        Path | None,
        typer.Option(
            help="Local DINOv2 checkpoint directory for L_feat; without it L_feat is off."
        ),
    ] = None,
    epochs: Annotated[int, typer.Option(min=1, help="Epochs over the training split.")] = 20,
    batch_size: Annotated[int, typer.Option(min=1, help="Samples per batch (per process).")] = 8,
    lr: Annotated[float, typer.Option(help="Peak AdamW learning rate.")] = 1e-3,
    max_steps: Annotated[
        int | None, typer.Option(help="Stop after this many optimizer steps (smoke runs).")
    ] = None,
    student_config: Annotated[
        Path | None,
        typer.Option(help="JSON file of StudentConfig fields (input size, widths, depth range)."),
    ] = None,
    num_workers: Annotated[int, typer.Option(min=0, help="DataLoader worker processes.")] = 2,
    seed: Annotated[int, typer.Option(help="Seed for init, sampling and augmentation.")] = 0,
    device: Annotated[
        str | None, typer.Option(help="torch device; default CUDA when present, else CPU.")
    ] = None,
    no_augment: Annotated[
        bool, typer.Option("--no-augment", help="Turn off photometric jitter and flips.")
    ] = False,
    resume: Annotated[
        bool, typer.Option("--resume", help="Continue the run saved in --out.")
    ] = False,
    init: Annotated[
        Path | None,
        typer.Option(
            help="Fine-tune: start from this checkpoint directory's weights (e.g. the shipped "
            "checkpoints/default) with a fresh optimizer and schedule; its config is the student's."
        ),
    ] = None,
) -> None:
    """Distil the reliability student from a teacher (paper: L_feat + L_task + L_SSIM).

    Runs unchanged under torchrun (DDP); writes model.safetensors and model_card.json to --out
    after every epoch, with validation metrics."""
    from trustnav_bus import setup_logging

    setup_logging()
    # A bad --student-config is answered before torch is imported.
    fields = _read_json_object(student_config, "--student-config") if student_config else None
    from trustnav_reliability.checkpoint import read_card
    from trustnav_reliability.config import StudentConfig
    from trustnav_reliability.data import AugmentConfig
    from trustnav_reliability.train import TrainConfig, fit, open_data

    try:
        if fields is not None:
            student = StudentConfig.from_dict(fields, str(student_config))
        elif init:
            # The card's config only: fit() loads and checks the weights.
            student = StudentConfig.from_dict(read_card(init)["config"], str(init))
        else:
            student = StudentConfig()
        cfg = TrainConfig(
            out=out,
            teacher=teacher,
            feature_teacher=feature_teacher,
            epochs=epochs,
            batch_size=batch_size,
            lr=lr,
            min_lr=min(1e-5, lr),
            max_steps=max_steps,
            num_workers=num_workers,
            seed=seed,
            device=device,
            resume=resume,
            init=init,
            student=student,
            augment=None if no_augment else AugmentConfig(),
        )
        card = fit(cfg, open_data(data))
    except (ValueError, FileNotFoundError) as exc:
        raise _fail(str(exc)) from None
    if card:
        typer.echo(f"wrote {out} ({card['model_id']}, {card['training']['steps']} steps)", err=True)


def evaluate(
    data: Annotated[Path, typer.Option(help="Dataset directory (manifest.json, shards/).")],
    ckpt: Annotated[
        Path | None,
        typer.Option(help="Checkpoint directory; default: the shipped checkpoints/default."),
    ] = None,
    split: Annotated[
        str, typer.Option(help="Dataset split to evaluate: train, val, test or all.")
    ] = "test",
    json_out: Annotated[
        bool, typer.Option("--json", help="Print the metrics as one JSON object on stdout.")
    ] = False,
    out: Annotated[
        Path | None, typer.Option(help="Also write overlay PNGs (RGB | student | teacher) here.")
    ] = None,
    backend: Annotated[str, typer.Option(help="Inference backend: eager or onnx.")] = "eager",
    max_samples: Annotated[
        int | None, typer.Option(min=1, help="Evaluate only the first N samples.")
    ] = None,
) -> None:
    """Score a student against the dataset's teacher maps: MAE, unreliable-region IoU at tau_h and
    tau_s, per-material recall, diffuse false-alarm rate and calibration error."""
    from trustnav_bus import setup_logging

    setup_logging()
    from trustnav_reliability.evaluate import evaluate as run_evaluate

    try:
        result = run_evaluate(data, ckpt, split, out, backend, max_samples=max_samples)  # type: ignore[arg-type]
    except (ValueError, FileNotFoundError) as exc:
        raise _fail(str(exc)) from None
    if json_out:
        typer.echo(json.dumps(result))
    else:
        for key, value in result.items():
            typer.echo(f"{key:>20}: {value}")


def bench(
    json_out: Annotated[
        bool, typer.Option("--json", help="Print the timings as one JSON object on stdout.")
    ] = False,
    ckpt: Annotated[
        Path | None, typer.Option(help="Student checkpoint; default: the shipped one.")
    ] = None,
    backend: Annotated[str, typer.Option(help="Student backend: onnx or eager.")] = "onnx",
    repeats: Annotated[int, typer.Option(min=1, help="Timed student runs (median).")] = 20,
    teacher_repeats: Annotated[int, typer.Option(min=1, help="Timed teacher runs.")] = 3,
    threads: Annotated[
        int | None, typer.Option(min=1, help="CPU threads for torch and ONNX Runtime.")
    ] = None,
    compare: Annotated[
        bool,
        typer.Option(
            "--compare", help="Also time each speed-up variant at 240x320 (printed to stderr)."
        ),
    ] = False,
) -> None:
    """Student ms per frame at 240x320 and 480x640 versus the CLIPSeg (ViT-B/16, 352x352, four
    prompts) and DINOv2-B teachers, their ratio and peak memory. A frame goes through the shipped
    pipeline: resized to the checkpoint's input resolution (network_input), the map upsampled
    back; student_ms_native runs the network at the frame's own resolution instead."""
    from trustnav_bus import setup_logging

    setup_logging()
    from trustnav_reliability.bench import compare_variants, run_bench
    from trustnav_reliability.checkpoint import CARD_FILE, CheckpointError

    if backend not in ("onnx", "eager"):
        raise _fail(f"--backend must be onnx or eager, got {backend!r}")
    if ckpt is not None and not (ckpt / CARD_FILE).is_file():
        # Only a missing shipped checkpoint falls back to timing a random student.
        raise _fail(f"--ckpt {ckpt}: no {CARD_FILE} (not a reliability checkpoint directory?)")
    try:
        if compare:
            variants = compare_variants(ckpt, repeats, 3, threads)
            typer.echo(f"student variants at 240x320 [ms]: {json.dumps(variants)}", err=True)
        result = run_bench(ckpt, backend, repeats, 3, teacher_repeats, threads)  # type: ignore[arg-type]
    except CheckpointError as exc:
        raise _fail(str(exc)) from None
    if json_out:
        typer.echo(json.dumps(result))
    else:
        for key, value in result.items():
            typer.echo(f"{key:>16}: {value}")


def service(
    config: Annotated[
        Path | None,
        typer.Option(
            "--config",
            help="JSON/TOML settings file with the fields of ReliabilitySettings (checkpoint, "
            "backend, device, input_height/input_width, threads) and a 'bus' table (connect, "
            "namespaces, instance).",
        ),
    ] = None,
    namespace: Annotated[
        list[str] | None,
        typer.Option("--namespace", "-n", help="Vehicle namespace to serve (repeatable)."),
    ] = None,
    checkpoint: Annotated[
        Path | None, typer.Option(help="Student checkpoint directory (default: the shipped one).")
    ] = None,
    verbose: Annotated[bool, typer.Option("--verbose", "-v", help="Debug logging.")] = False,
) -> None:
    """Run the student on camera/rgbd (newest frame only) and publish reliability/map: the map at
    the frame's resolution, F_I and F_S tokens, source frame id and stamp, model id."""
    from trustnav_bus import SettingsError, setup_logging

    setup_logging(verbose)
    from trustnav_reliability.checkpoint import CheckpointError
    from trustnav_reliability.service import ReliabilitySettings, run

    try:
        settings = ReliabilitySettings.load(
            config, checkpoint=checkpoint, bus={"namespaces": namespace or None}
        )
    except SettingsError as error:
        raise _fail(str(error)) from None
    try:
        run(settings)
    except CheckpointError as error:
        raise _fail(str(error)) from None


def features(
    data: Annotated[Path, typer.Option("--data", help="Dataset directory.")],
    ckpt: Annotated[
        Path | None,
        typer.Option("--ckpt", help="Student checkpoint directory (default: the shipped one)."),
    ] = None,
    out: Annotated[
        Path | None, typer.Option("--out", help="Where <split>.npz go (default DATA/features).")
    ] = None,
    threads: Annotated[
        int | None,
        typer.Option(
            "--threads", min=1, help="CPU threads (1 beside another job on a small machine)."
        ),
    ] = None,
) -> None:
    """Export the student's planner features F_I and F_S for every sample (what
    `trustnav train planner --features` reads)."""
    from trustnav_bus import setup_logging

    setup_logging()
    from rich.progress import Progress

    from trustnav_reliability.checkpoint import CheckpointError
    from trustnav_reliability.features import export_features
    from trustnav_schemas.dataset import DatasetError

    failure = None
    with Progress(transient=True) as bar:
        task = bar.add_task("features", total=None)

        def advance(split: str, done: int, total: int) -> None:
            bar.update(task, description=f"features {split}", completed=done, total=total)

        try:
            summary = export_features(
                data, out or data / "features", ckpt, progress=advance, threads=threads
            )
        except (DatasetError, CheckpointError) as exc:
            failure = exc
    if failure is not None:  # after the (transient) bar is gone
        raise _fail(str(failure))
    typer.echo(json.dumps(summary))


reliability_app = typer.Typer(
    help="Reliability tools beyond train/eval/bench.", no_args_is_help=True
)
reliability_app.command("features")(features)


def _app() -> typer.Typer:
    """All commands under one app, for `python -m trustnav_reliability.cli` (e.g. under torchrun)."""
    app = typer.Typer(
        help="trustnav reliability: train, evaluate, benchmark and serve the student."
    )
    app.command("train")(train)
    app.command("evaluate")(evaluate)
    app.command("bench")(bench)
    app.command("service")(service)
    return app


if __name__ == "__main__":
    _app()()
