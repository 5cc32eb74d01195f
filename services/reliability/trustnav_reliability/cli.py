"""Command-line entry points: `trustnav train|eval|bench|service reliability`.

Imports fast (no torch, transformers or cv2 at module level); the work happens in the modules
each command imports when it runs.
"""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path
from typing import Annotated, Any

import typer

logger = logging.getLogger(__name__)


def _setup_logging(verbose: bool = False) -> None:
    logging.basicConfig(
        level=logging.DEBUG if verbose else logging.INFO,
        stream=sys.stderr,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )


def _read_json_object(path: Path, what: str) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise typer.BadParameter(f"{what} {path}: cannot read JSON ({exc})") from None
    if not isinstance(data, dict):
        raise typer.BadParameter(f"{what} {path}: expected a JSON object")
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
) -> None:
    """Distil the reliability student from a teacher (paper: L_feat + L_task + L_SSIM).

    Runs unchanged under torchrun (DDP); writes model.safetensors and model_card.json to --out
    after every epoch, with validation metrics."""
    _setup_logging()
    from trustnav_reliability.config import StudentConfig
    from trustnav_reliability.data import AugmentConfig
    from trustnav_reliability.train import TrainConfig, fit, open_data

    try:
        student = (
            StudentConfig.from_dict(
                _read_json_object(student_config, "--student-config"), str(student_config)
            )
            if student_config
            else StudentConfig()
        )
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
            student=student,
            augment=None if no_augment else AugmentConfig(),
        )
        card = fit(cfg, open_data(data))
    except (ValueError, FileNotFoundError) as exc:
        logger.error("%s", exc)
        raise typer.Exit(code=2) from None
    if card:
        typer.echo(f"wrote {out} ({card['model_id']}, {card['training']['steps']} steps)", err=True)


def _app() -> typer.Typer:
    """All commands under one app, for `python -m trustnav_reliability.cli` (e.g. under torchrun)."""
    app = typer.Typer(
        help="trustnav reliability: train, evaluate, benchmark and serve the student."
    )
    app.command("train")(train)
    return app


if __name__ == "__main__":
    _app()()
