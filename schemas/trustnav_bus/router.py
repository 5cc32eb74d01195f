"""A zenoh router as a Python session in router mode (the upstream zenohd is not on PyPI).

Run ``python -m trustnav_bus.router --listen tcp/127.0.0.1:7447`` or ``trustnav router``.
"""

import argparse
import json
import logging
import signal
import threading
from pathlib import Path

import zenoh

from trustnav_bus.settings import DEFAULT_ROUTER, SettingsError, zenoh_error_text

log = logging.getLogger(__name__)


def router_config(listen: list[str], config_file: Path | None = None) -> "zenoh.Config":
    """Router-mode config listening on ``listen``; a JSON5 file (access control, auth) goes first."""
    if config_file is not None:
        if not Path(config_file).is_file():
            raise SettingsError(f"zenoh config file {config_file} does not exist")
        try:
            config = zenoh.Config.from_file(str(config_file))
        except zenoh.ZError as error:
            raise SettingsError(
                f"zenoh config file {config_file}: {zenoh_error_text(error)}"
            ) from None
    else:
        config = zenoh.Config()
    config.insert_json5("mode", json.dumps("router"))
    try:
        config.insert_json5("listen/endpoints", json.dumps(listen))
    except zenoh.ZError as error:
        raise SettingsError(f"--listen {', '.join(listen)}: {zenoh_error_text(error)}") from None
    config.insert_json5("scouting/multicast/enabled", "false")
    return config


def serve(
    listen: list[str], config_file: Path | None = None, stop: threading.Event | None = None
) -> None:
    """Run a router until SIGINT/SIGTERM (main thread) or ``stop`` is set."""
    stop = stop or threading.Event()
    if threading.current_thread() is threading.main_thread():
        for signum in (signal.SIGINT, signal.SIGTERM):
            signal.signal(signum, lambda *_: stop.set())
    with zenoh.open(router_config(listen, config_file)):
        log.info("zenoh router listening on %s", ", ".join(listen))
        stop.wait()
    log.info("zenoh router stopped")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument(
        "--listen", action="append", help=f"endpoint (repeatable), default {DEFAULT_ROUTER}"
    )
    parser.add_argument(
        "--config", type=Path, help="zenoh JSON5 config file (access control, auth)"
    )
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    serve(args.listen or [DEFAULT_ROUTER], args.config)


if __name__ == "__main__":
    main()
