"""Command-line entry points: `trustnav service|bench mapping` (`trustnav eval mapping` is the
evaluation harness's, trustnav_eval).

Imports fast (numpy-free at module level); each command imports the modules it needs when it runs.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Annotated

import typer

log = logging.getLogger(__name__)


def _fail(message: str) -> typer.Exit:
    """Print ``error: message`` as one line on stderr; the Exit (status 2) to raise."""
    typer.echo(f"error: {message}", err=True)
    return typer.Exit(2)


def service(
    config: Annotated[
        Path | None,
        typer.Option(
            "--config",
            help="JSON/TOML settings file with the fields of MappingSettings: reliability_wait_s, "
            "a 'mapping' table (resolution_m, local_extent_m, tau_hard, ...) and a 'bus' table "
            "(connect, namespaces, instance).",
        ),
    ] = None,
    namespace: Annotated[
        list[str] | None,
        typer.Option("--namespace", "-n", help="Vehicle namespace to map (repeatable)."),
    ] = None,
    verbose: Annotated[bool, typer.Option("--verbose", "-v", help="Debug logging.")] = False,
) -> None:
    """Fuse camera/rgbd and reliability/map into the two-layer ESDF: publishes mapping/esdf and
    answers mapping/query (distance and gradient at points)."""
    from trustnav_bus import SettingsError, setup_logging
    from trustnav_mapping.service import MappingSettings, run

    setup_logging(verbose)
    try:
        settings = MappingSettings.load(config, bus={"namespaces": namespace or None})
    except SettingsError as error:
        raise _fail(str(error)) from None
    run(settings)


def bench(
    frames: Annotated[int, typer.Option(min=5, help="Timed updates per resolution.")] = 40,
    threads: Annotated[
        int, typer.Option(min=1, help="Threads of the distance transform (edt).")
    ] = 1,
    as_json: Annotated[
        bool, typer.Option("--json", help="Print one JSON object on stdout.")
    ] = False,
) -> None:
    """Milliseconds per full update (integration + both ESDF layers) on the default grid at
    320x240 and 640x480, from synthetic depth of a box world with a glass pane, and peak memory."""
    from trustnav_bus import setup_logging
    from trustnav_mapping.bench import run_bench

    setup_logging()
    result = run_bench(frames=frames, edt_threads=threads)
    if as_json:
        typer.echo(json.dumps(result))
        return
    for size, stats in result["update_ms"].items():
        typer.echo(f"{size}: p50 {stats['p50']:.1f} ms, p95 {stats['p95']:.1f} ms")
    typer.echo(f"peak RSS {result['peak_rss_mb']:.0f} MB")
