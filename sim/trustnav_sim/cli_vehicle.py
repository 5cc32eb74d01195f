"""`trustnav sim vehicle` and `trustnav service sim_vehicle`: the simulated Copter on a MAVLink link.

It is a simulator of the MAVLink subset the gateway uses, not ArduPilot SITL (see the gateway
README for pointing the gateway at SITL or a real vehicle instead). Imports fast.
"""

from __future__ import annotations

import logging
import threading
from pathlib import Path
from typing import Annotated

import typer

logger = logging.getLogger(__name__)

#: Pairs with the gateway's default `udpin:127.0.0.1:14550`, as ArduPilot SITL's UDP output does.
DEFAULT_CONNECTION = "udpout:127.0.0.1:14550"

MavlinkOption = Annotated[
    str,
    typer.Option(
        "--mavlink",
        help="MAVLink connection: udpout:HOST:PORT (send to a gateway listening there), "
        "udpin:HOST:PORT, tcpin:HOST:PORT (serve like SITL's tcp:5760).",
    ),
]


def _fail(message: str) -> typer.Exit:
    typer.echo(f"error: {message}", err=True)
    return typer.Exit(2)


def _parse_start(text: str) -> tuple[float, float, float]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 3:
        raise _fail(f"--start must be X,Y,Z in metres (world ENU), got {text!r}")
    return values


def vehicle(
    mavlink: MavlinkOption = DEFAULT_CONNECTION,
    start: Annotated[
        str, typer.Option("--start", help="Start position X,Y,Z in metres, world ENU.")
    ] = "0,0,0",
    yaw: Annotated[
        float, typer.Option("--yaw", help="Start heading in radians, ENU (0 = east).")
    ] = 0.0,
    system_id: Annotated[
        int, typer.Option("--system-id", min=1, max=255, help="MAVLink system id.")
    ] = 1,
    duration: Annotated[
        float | None, typer.Option("--duration", min=0.1, help="Stop after this many seconds.")
    ] = None,
    verbose: Annotated[bool, typer.Option("--verbose", "-v", help="Debug logging.")] = False,
) -> None:
    """Fly a simulated ArduPilot Copter (the quadrotor model at its fixed physics rate) behind a
    MAVLink link: HEARTBEAT, COMMAND_ACK, arming checks, takeoff, land, modes, message intervals,
    SET_POSITION_TARGET_LOCAL_NED and the guided timeout. Not ArduPilot SITL."""
    from trustnav_bus import setup_logging
    from trustnav_sim.mavlink_vehicle import MavlinkVehicle, SimVehicleConfig

    setup_logging(verbose)
    try:
        config = SimVehicleConfig(
            system_id=system_id, start_position=_parse_start(start), start_yaw_rad=yaw
        )
        sim = MavlinkVehicle(mavlink, config)
    except (ValueError, OSError) as error:
        raise _fail(f"--mavlink {mavlink}: {error}") from None
    logger.info("simulated Copter (sysid %d) on %s", system_id, mavlink)
    try:
        sim.run(duration)
    except KeyboardInterrupt:
        sim.stop()
    logger.info("simulated Copter stopped: %s", dict(sim.counters))


def register(app: typer.Typer) -> None:
    """Add `vehicle` to the `trustnav sim` group."""
    app.command("vehicle")(vehicle)


def vehicle_service(
    mavlink: Annotated[
        str | None,
        typer.Option("--mavlink", help=f"MAVLink connection (default {DEFAULT_CONNECTION})."),
    ] = None,
    config: Annotated[
        Path | None,
        typer.Option("--config", help="JSON/TOML settings: mavlink, start, yaw, [bus]."),
    ] = None,
    namespace: Annotated[
        list[str] | None,
        typer.Option("--namespace", "-n", help="Vehicle namespace it reports status in."),
    ] = None,
    verbose: Annotated[bool, typer.Option("--verbose", "-v", help="Debug logging.")] = False,
) -> None:
    """The simulated Copter as a service: as `trustnav sim vehicle`, plus liveliness and a
    ServiceStatus (message counters) on the bus, so `trustnav up` can supervise it."""
    from pydantic import Field
    from pydantic_settings import SettingsConfigDict

    from trustnav_bus import Node, ServiceSettings, SettingsError, setup_logging
    from trustnav_sim.mavlink_vehicle import MODE_NAMES, MavlinkVehicle, SimVehicleConfig

    class SimVehicleSettings(ServiceSettings):
        model_config = SettingsConfigDict(
            env_prefix="TRUSTNAV_SIM_VEHICLE_", extra="forbid", env_nested_delimiter="__"
        )
        mavlink: str = Field(default=DEFAULT_CONNECTION, description="MAVLink connection")
        start: tuple[float, float, float] = Field(default=(0.0, 0.0, 0.0), description="[m] ENU")
        yaw: float = Field(default=0.0, allow_inf_nan=False, description="[rad] ENU start heading")

    setup_logging(verbose)
    try:
        settings = SimVehicleSettings.load(
            config, mavlink=mavlink, bus={"namespaces": namespace or None}
        )
        sim = MavlinkVehicle(
            settings.mavlink,
            SimVehicleConfig(start_position=settings.start, start_yaw_rad=settings.yaw),
        )
    except SettingsError as error:
        raise _fail(str(error)) from None
    except (ValueError, OSError) as error:
        raise _fail(f"mavlink {settings.mavlink}: {error}") from None
    with Node("sim_vehicle", settings.bus) as node:
        thread = threading.Thread(target=sim.run, name="sim-vehicle", daemon=True)
        thread.start()
        node.stats.note("mavlink", settings.mavlink)
        reported: dict[str, int] = {}
        while node.running and thread.is_alive():
            node.wait(1.0)
            for name, value in sim.counters.items():
                node.stats.count(name, value - reported.get(name, 0))
                reported[name] = value
            _, mode, armed = sim.snapshot()
            node.stats.note("mode", MODE_NAMES.get(mode, str(mode)))
            node.stats.note("armed", str(armed))
        sim.stop()
        thread.join(timeout=2.0)
