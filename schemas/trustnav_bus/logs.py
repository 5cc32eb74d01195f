"""The logging every trustnav command sets up: records on stderr (stdout stays for its output).

Light on purpose (the standard library only), but ``import trustnav_bus.logs`` runs the package's
``__init__`` (zenoh, pydantic): commands that must import fast import it when they run.
"""

from __future__ import annotations

import logging
import sys

FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"


def setup_logging(verbose: bool = False, default_level: int = logging.INFO) -> None:
    """Root logging on stderr: DEBUG with ``verbose``, else ``default_level``.

    Where the root logger already has a handler (``trustnav`` configured it from --log-level
    before the subcommand ran) its level is kept, unless ``verbose`` asks for DEBUG."""
    root = logging.getLogger()
    if not root.handlers:
        logging.basicConfig(
            level=logging.DEBUG if verbose else default_level, stream=sys.stderr, format=FORMAT
        )
    elif verbose:
        root.setLevel(logging.DEBUG)
