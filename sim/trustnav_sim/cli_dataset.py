"""`trustnav dataset generate|info|preview` and `trustnav bench dataset`.

Thin adapters over trustnav_sim.dataset and trustnav_sim.preview; heavy libraries (open3d,
OpenCV, matplotlib) are imported inside the commands so the CLI starts fast."""

from __future__ import annotations

import json
import logging
import sys
import tempfile
import time
from pathlib import Path
from typing import Annotated

import typer

logger = logging.getLogger(__name__)

dataset_app = typer.Typer(
    name="dataset",
    help="Training datasets from the simulated warehouse: generate, merge, inspect, preview.",
    no_args_is_help=True,
)


@dataset_app.command("generate")
def generate(
    out: Annotated[
        Path, typer.Option("--out", help="dataset directory (created; an existing one is resumed)")
    ],
    scenes: Annotated[
        int, typer.Option("--scenes", help="number of scenes (one shard each)", min=1)
    ] = 10,
    samples_per_scene: Annotated[
        int, typer.Option("--samples-per-scene", help="samples drawn in each scene", min=1)
    ] = 16,
    seed: Annotated[
        int, typer.Option("--seed", help="dataset seed: same seed, same data", min=0)
    ] = 0,
    workers: Annotated[int, typer.Option("--workers", help="worker processes", min=1)] = 1,
    scene_files: Annotated[
        Path | None,
        typer.Option(
            "--scene-files", help="directory of scene JSON files to use instead of generated scenes"
        ),
    ] = None,
    scene_start: Annotated[
        int,
        typer.Option(
            "--scene-start",
            help="first scene index of this run (cluster jobs split the range)",
            min=0,
        ),
    ] = 0,
    glass_rooms: Annotated[
        float,
        typer.Option(
            "--glass-rooms",
            help="0..1: chance of each of up to two glass-walled rooms per generated scene "
            "(views from inside look out through glass on every side)",
            min=0.0,
            max=1.0,
        ),
    ] = 0.0,
    width: Annotated[int, typer.Option("--width", help="image width [px]", min=16)] = 320,
    height: Annotated[int, typer.Option("--height", help="image height [px]", min=16)] = 240,
    split: Annotated[
        str,
        typer.Option(
            "--split",
            help="train,val,test shares of the scenes; '0,0,1' makes a held-out test set "
            "(e.g. of hand-written --scene-files)",
        ),
    ] = "0.8,0.1,0.1",
    compress: Annotated[
        bool,
        typer.Option(
            "--compress/--no-compress", help="deflate shards (about 4x smaller, slower to write)"
        ),
    ] = False,
    as_json: Annotated[
        bool, typer.Option("--json", help="print the manifest's counts as one JSON object")
    ] = False,
) -> None:
    """Generate a dataset: rendered views, teacher maps and expert trajectories, a shard per scene.

    An interrupted run resumes: finished shards are verified and kept. On a cluster, give every job
    the same options and its own --scene-start/--scenes range over one shared --out directory; the
    manifest lists every finished shard (run the full range once more at the end to re-verify)."""
    from rich.markup import escape

    from trustnav_bus.progress import progress_bar
    from trustnav_schemas.dataset import DatasetError
    from trustnav_sim.dataset import DatasetConfig, generate_dataset
    from trustnav_sim.scene import SceneConfig

    _configure_logging()
    try:
        shares = tuple(float(v) for v in split.split(","))
    except ValueError:
        raise _fail(f"--split {split!r}: expected three numbers, e.g. 0.8,0.1,0.1") from None
    try:
        config = DatasetConfig(
            split=shares,
            seed=seed,
            scenes=scenes,
            samples_per_scene=samples_per_scene,
            scene_start=scene_start,
            width=width,
            height=height,
            compress=compress,
            scene=SceneConfig(glass_room_p=glass_rooms),
        )
    except ValueError as error:
        raise _fail(_one_line(error)) from None
    progress = progress_bar()
    failure = None
    with progress:
        task = progress.add_task("generating samples", total=scenes * samples_per_scene)

        def on_shard(record, reused: bool) -> None:
            # A scene that ran out of attempts has fewer samples: advance by what it was worth.
            progress.advance(task, samples_per_scene)
            if reused:
                progress.update(task, description="resuming")
            else:
                progress.update(
                    task,
                    description=f"generating (last: {record.scene_id}, {record.samples} samples)",
                )

        try:
            manifest = generate_dataset(
                out, config, workers=workers, scene_files=scene_files, on_shard=on_shard
            )
        except DatasetError as error:
            failure = error
    if failure is not None:  # after the bar's last frame, so the error is the last line
        # One line, never wrapped at the terminal's width; the message is not markup.
        progress.console.print(f"[red]error:[/red] {escape(str(failure))}", soft_wrap=True)
        raise typer.Exit(2)
    counts = manifest["counts"]
    _report_counts(out, counts, as_json, f"; dropped {counts['dropped']}")


@dataset_app.command("merge")
def merge(
    out: Annotated[Path, typer.Option("--out", help="dataset directory to create (new or empty)")],
    sources: Annotated[
        list[Path], typer.Argument(help="two or more dataset directories to combine")
    ],
    as_json: Annotated[
        bool, typer.Option("--json", help="print the merged counts as one JSON object")
    ] = False,
) -> None:
    """Combine datasets into one by symbolic links (no copy), e.g. to train on several at once.

    Every shard keeps its split, size and sha256, so `dataset info` and the trainers verify the
    linked files as usual. The sources must share resolution, horizon and waypoint spacing, and no
    scene may be in two of them. Keep the sources in place: the links point at them.

    Example: trustnav dataset merge --out data/mixed data/ds3 data/ds4"""
    from trustnav_schemas.dataset import DatasetError
    from trustnav_sim.dataset import merge_datasets

    _configure_logging()
    try:
        manifest = merge_datasets(out, list(sources))
    except DatasetError as error:
        raise _fail(str(error)) from None
    _report_counts(out, manifest["counts"], as_json, f" from {len(sources)} datasets")


@dataset_app.command("info")
def info(
    directory: Annotated[Path, typer.Argument(help="dataset directory")],
    split: Annotated[
        str | None, typer.Option("--split", help="train, val or test (default: all)")
    ] = None,
    fast: Annotated[
        bool, typer.Option("--fast", help="check sizes and members only, not sha256 and arrays")
    ] = False,
    as_json: Annotated[bool, typer.Option("--json", help="print one JSON object")] = False,
) -> None:
    """Verify a dataset (manifest, every shard's sha256 and arrays) and print its counts.

    Corrupted shards are listed with the reason and the command exits with status 1; readers
    skip such shards."""
    from trustnav_schemas.dataset import DatasetError, open_dataset

    _configure_logging()
    try:
        dataset = open_dataset(directory, split, verify="fast" if fast else "full")
    except DatasetError as error:
        raise _fail(str(error)) from None
    report = {
        "samples": len(dataset),
        "scenes": len(dataset.scene_ids()),
        "splits": list(dataset.splits),
        "code_version": dataset.manifest.raw.get("code_version"),
        "resolution": list(dataset.manifest.resolution),
        "horizon": dataset.manifest.horizon,
        "dt_s": dataset.manifest.dt_s,
        "dropped": dataset.manifest.raw.get("counts", {}).get("dropped", {}),
        "skipped_shards": [{"file": s.file, "reason": s.reason} for s in dataset.skipped],
    }
    if as_json:
        typer.echo(json.dumps(report))
    else:
        typer.echo(
            f"{directory}: {report['samples']} samples, {report['scenes']} scenes, {report['resolution'][0]}x"
            f"{report['resolution'][1]}, H={report['horizon']} dt={report['dt_s']} s, code {report['code_version']}"
        )
        for skipped in dataset.skipped:
            typer.echo(f"corrupted shard skipped: {skipped.file}: {skipped.reason}", err=True)
    if dataset.skipped:
        raise typer.Exit(1)


@dataset_app.command("preview")
def preview(
    directory: Annotated[Path, typer.Argument(help="dataset directory")],
    out: Annotated[Path, typer.Option("--out", help="PNG file to write")] = Path("sheet.png"),
    samples: Annotated[int, typer.Option("--samples", help="rows on the sheet", min=1, max=40)] = 6,
    split: Annotated[
        str | None, typer.Option("--split", help="train, val or test (default: all)")
    ] = None,
) -> None:
    """Write a contact sheet PNG of samples, one row each.

    Columns: RGB | stereo depth | true depth | teacher map | top-down scene with start, goal and
    expert path."""
    from trustnav_schemas.dataset import DatasetError, open_dataset
    from trustnav_sim.preview import contact_sheet

    _configure_logging()
    try:
        dataset = open_dataset(directory, split)
        path = contact_sheet(dataset, out, samples)
    except DatasetError as error:
        raise _fail(str(error)) from None
    except OSError as error:
        raise _fail(f"cannot write {out}: {error.strerror or error}") from None
    for skipped in dataset.skipped:
        typer.echo(f"corrupted shard skipped: {skipped.file}: {skipped.reason}", err=True)
    typer.echo(f"wrote {path}", err=True)


def bench_dataset(
    as_json: Annotated[bool, typer.Option("--json", help="print one JSON object")] = False,
    workers: Annotated[int, typer.Option("--workers", help="worker processes", min=1)] = 2,
    width: Annotated[int, typer.Option("--width", help="image width [px]", min=16)] = 320,
    height: Annotated[int, typer.Option("--height", help="image height [px]", min=16)] = 240,
    scenes: Annotated[
        int | None,
        typer.Option("--scenes", help="scenes to generate (default 2 per worker)", min=1),
    ] = None,
    samples_per_scene: Annotated[
        int,
        typer.Option(
            "--samples-per-scene", help="samples per scene (as `dataset generate`'s default)", min=1
        ),
    ] = 16,
    seed: Annotated[int, typer.Option("--seed", help="dataset seed", min=0)] = 0,
) -> None:
    """Samples per second of dataset generation with warm worker processes.

    Times render, stereo, teacher, expert and shard writing into a temporary directory."""
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context

    from trustnav_sim.dataset import DatasetConfig, _worker_init, generate_dataset, warm_up

    _configure_logging()
    config = DatasetConfig(
        seed=seed,
        scenes=scenes or 2 * workers,
        samples_per_scene=samples_per_scene,
        width=width,
        height=height,
    )
    with (
        tempfile.TemporaryDirectory(prefix="trustnav-bench-dataset-") as tmp,
        ProcessPoolExecutor(
            workers, mp_context=get_context("spawn"), initializer=_worker_init
        ) as pool,
    ):
        # Worker start-up (imports) is not generation speed: warm every worker first.
        for future in [pool.submit(warm_up, i) for i in range(workers)]:
            future.result()
        t0 = time.perf_counter()
        manifest = generate_dataset(Path(tmp) / "bench", config, workers=workers, executor=pool)
        elapsed = time.perf_counter() - t0
    samples = manifest["counts"]["samples"]
    result = {
        "samples_per_s": round(samples / elapsed, 3),
        "workers": workers,
        "resolution": f"{width}x{height}",
    }
    if as_json:
        typer.echo(json.dumps(result))
    else:
        typer.echo(
            f"{samples} samples in {elapsed:.1f} s: {result['samples_per_s']:.2f} samples/s ({workers} workers, {width}x{height})"
        )


def _report_counts(out: Path, counts: dict, as_json: bool, tail: str) -> None:
    """Print a manifest's counts: one JSON object, or a line per dataset ending in ``tail``."""
    if as_json:
        typer.echo(json.dumps(counts))
        return
    split_text = ", ".join(f"{k} {v['samples']}" for k, v in counts["per_split"].items())
    typer.echo(
        f"{out}: {counts['samples']} samples in {counts['scenes']} scenes ({split_text}){tail}"
    )


def _fail(message: str) -> typer.Exit:
    typer.echo(f"error: {message}", err=True)
    return typer.Exit(2)


def _one_line(error: ValueError) -> str:
    """A ValueError's text on one line (pydantic's ValidationError spans several)."""
    from pydantic import ValidationError

    from trustnav_bus.settings import validation_problems

    if isinstance(error, ValidationError):
        return validation_problems(error)
    return " ".join(str(error).split())


def _configure_logging() -> None:
    if not logging.getLogger().handlers:
        logging.basicConfig(
            stream=sys.stderr, level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s"
        )
