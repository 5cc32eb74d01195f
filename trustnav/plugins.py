"""Discovery of the commands and services that installed trustnav packages contribute.

Each package declares entry points in its pyproject (groups below); a package that is not installed
simply contributes nothing, so a companion computer with only the gateway still has a working CLI.
"""

import logging
from dataclasses import dataclass
from importlib.metadata import EntryPoint, entry_points
from typing import Any

log = logging.getLogger(__name__)

GROUP_APPS = "trustnav.cli"
GROUP_SERVICES = "trustnav.services"
GROUP_TRAIN = "trustnav.train"
GROUP_EVAL = "trustnav.eval"
GROUP_BENCH = "trustnav.bench"


@dataclass(frozen=True)
class Plugin:
    """An entry point, loaded or with the reason it could not be."""

    name: str
    target: str
    obj: Any | None
    error: str | None


def _load(entry: EntryPoint) -> Plugin:
    try:
        return Plugin(entry.name, entry.value, entry.load(), None)
    except Exception as error:  # a broken plugin must not take the whole CLI down
        log.debug("entry point %s = %s failed", entry.name, entry.value, exc_info=True)
        return Plugin(entry.name, entry.value, None, f"{type(error).__name__}: {error}")


def plugins(group: str) -> list[Plugin]:
    """Every entry point of ``group``, sorted by name, loaded."""
    return [_load(e) for e in sorted(entry_points(group=group), key=lambda e: e.name)]


def service_names() -> list[str]:
    """Names of the services installed (without importing them)."""
    return sorted(e.name for e in entry_points(group=GROUP_SERVICES))
