"""The logging every trustnav command sets up: records on stderr (stdout stays for its output).

Light on purpose (the standard library only), but ``import trustnav_bus.logs`` runs the package's
``__init__`` (zenoh, pydantic): commands that must import fast import it when they run.
"""

from __future__ import annotations

import logging
import sys

FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"


def setup_logging(verbose: bool = False, default_level: int = logging.INFO) -> None:
    """Root logging on stderr: DEBUG with ``verbose``, else ``default_level``. Like
    `logging.basicConfig`, it does nothing where the root logger already has a handler."""
    logging.basicConfig(
        level=logging.DEBUG if verbose else default_level,
        stream=sys.stderr,
        format=FORMAT,
    )
