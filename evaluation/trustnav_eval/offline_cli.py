"""The offline evals' commands: `trustnav eval planner` and `trustnav eval mapping`.

Imports fast (no torch, numpy or the simulator at module level); each command imports what it
needs when it runs.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Annotated

import typer

logger = logging.getLogger(__name__)


class _progress_bar:
    """A progress bar on stderr; the context value is a callback (done, total)."""

    def __init__(self, description: str) -> None:
        from trustnav_bus.progress import progress_bar

        self._progress = progress_bar()
        self._description = description
        self._task = None

    def __enter__(self):
        self._progress.start()
        self._task = self._progress.add_task(self._description, total=None)

        def advance(done: int, total: int) -> None:
            self._progress.update(self._task, completed=done, total=total)

        return advance

    def __exit__(self, *exc) -> None:
        self._progress.stop()


def planner(
    data: Annotated[
        Path, typer.Option("--data", help="trustnav dataset directory; its test split is scored.")
    ],
    as_json: Annotated[
        bool, typer.Option("--json", help="Print one JSON object on stdout.")
    ] = False,
    out: Annotated[
        Path | None,
        typer.Option(
            "--out",
            help="Also write planner_eval.json, tables.md (Tables 1 and 2), samples.csv (per "
            "sample and method) and trajectories.png here.",
        ),
    ] = None,
    checkpoints: Annotated[
        Path | None,
        typer.Option(
            "--checkpoints",
            help="Directory with one planner checkpoint per variant: ego, delta, "
            "ego-no-reliability, delta-no-reliability, visual-only (default: the shipped ones).",
        ),
    ] = None,
    reliability_ckpt: Annotated[
        Path | None,
        typer.Option(
            "--reliability-ckpt",
            help="Reliability student checkpoint directory (default: the shipped one); must be the "
            "student whose features the planners were trained on.",
        ),
    ] = None,
    samples: Annotated[
        int | None,
        typer.Option(
            "--samples", min=1, help="Evaluate N samples spread over the split (default: all)."
        ),
    ] = None,
    split: Annotated[str, typer.Option("--split", help="Dataset split to score.")] = "test",
    k: Annotated[int, typer.Option("--k", min=1, help="Candidates per plan.")] = 16,
    steps: Annotated[int, typer.Option("--steps", min=1, help="DDIM steps per plan.")] = 7,
    threads: Annotated[int, typer.Option("--threads", min=1, help="torch intra-op threads.")] = 1,
    max_subgoal_m: Annotated[
        float,
        typer.Option(
            "--max-subgoal-m",
            min=0.1,
            help="Planner sub-goal clipping [m]; the default leaves the dataset's goals unclipped.",
        ),
    ] = 10.0,
    verbose: Annotated[bool, typer.Option("--verbose", "-v", help="Debug logging.")] = False,
) -> None:
    """Score ours (ego/delta; full, without reliability, without guidance), the visual-only and
    classical-depth baselines and the expert on held-out samples, from stereo depth and the
    student's reliability map, against the true scene geometry (glass is a wall)."""
    from trustnav_bus import setup_logging

    setup_logging(verbose)
    from trustnav_eval.planner_eval import EvaluationError, run_evaluation, write_report
    from trustnav_schemas.dataset import DatasetError

    failure = None
    with _progress_bar("eval planner") as advance:
        try:
            result = run_evaluation(
                data,
                checkpoints,
                reliability_ckpt,
                n_samples=samples,
                split=split,
                num_candidates=k,
                steps=steps,
                threads=threads,
                max_subgoal_m=max_subgoal_m,
                progress=advance,
            )
        except (EvaluationError, DatasetError, FileNotFoundError) as exc:
            failure = exc
    if failure is not None:  # after the bar's last frame, so the error is the last line
        typer.echo(f"error: {failure}", err=True)
        raise typer.Exit(2)
    if out is not None:
        for path in write_report(result, out):
            logger.info("wrote %s", path)
    report = result.to_json()
    if as_json:
        typer.echo(json.dumps(report))
        return
    from trustnav_eval.planner_eval import TABLE1, TABLE2, markdown_table

    typer.echo(markdown_table(report["rows"], TABLE1, "Table 1"))
    typer.echo(markdown_table(report["rows"], TABLE2, "Table 2"))


def mapping(
    data: Annotated[
        Path, typer.Option("--data", help="Dataset directory (manifest.json, scenes/, shards/).")
    ],
    split: Annotated[str, typer.Option(help="Split to evaluate: train, val or test.")] = "test",
    reliability_ckpt: Annotated[
        Path | None,
        typer.Option(
            "--reliability-ckpt",
            help="Reliability student checkpoint directory; without it the dataset's teacher maps "
            "are the reliability input.",
        ),
    ] = None,
    max_frames: Annotated[
        int | None, typer.Option(min=1, help="Stop after this many frames (smoke runs).")
    ] = None,
    as_json: Annotated[
        bool, typer.Option("--json", help="Print one JSON object on stdout.")
    ] = False,
) -> None:
    """ESDF error against the scenes' true signed distance where depth is valid and reliable, and
    the share of glass surface in view that the hard layer covers, with and without reliability."""
    from trustnav_bus import setup_logging
    from trustnav_eval.mapping_eval import run_evaluation

    setup_logging()
    try:
        result = run_evaluation(data, split, reliability_ckpt, max_frames)
    except ValueError as error:  # DatasetError, SceneError and CheckpointError are ValueErrors
        typer.echo(f"error: {error}", err=True)
        raise typer.Exit(2) from None
    except RuntimeError as error:
        typer.echo(f"error: {error}", err=True)
        raise typer.Exit(1) from None
    if as_json:
        typer.echo(json.dumps(result))
        return
    typer.echo(json.dumps(result, indent=2))
