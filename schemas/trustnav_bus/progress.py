"""The progress bar every long trustnav command shows: on stderr (stdout stays for --json and
other output), with the count done, the time taken and the time left."""

from __future__ import annotations

from typing import Any


def progress_bar(enabled: bool = True, *fields: str, transient: bool = False) -> Any:
    """A rich ``Progress``: description, bar, done/total, elapsed, time left, then each of
    ``fields`` (column templates such as "{task.fields[loss]}"). Disabled, it shows nothing
    (a rank other than 0, a --quiet run)."""
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        *(TextColumn(f) for f in fields),
        console=Console(stderr=True),
        disable=not enabled,
        transient=transient,
    )
