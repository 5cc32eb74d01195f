"""`trustnav service vehicle_gateway` and the hands-on `trustnav vehicle ...` commands.

Safe to import (no pymavlink, zenoh or numpy work at import time); each command imports what it
needs. Every vehicle command prints one JSON object on stdout; logs go to stderr.
"""

from __future__ import annotations

import itertools
import json
import logging
import time
from pathlib import Path
from typing import Annotated

import typer

logger = logging.getLogger(__name__)

vehicle_app = typer.Typer(
    name="vehicle",
    help="Command the vehicle through a running gateway (arm, takeoff, land, hold) and check it "
    "with test patterns. Each prints one JSON object.",
    no_args_is_help=True,
)

NamespaceOption = Annotated[
    str, typer.Option("--namespace", "-n", help="Vehicle namespace (the gateway's).")
]
ConnectOption = Annotated[
    list[str] | None,
    typer.Option("--connect", "-c", help="zenoh endpoint(s), default tcp/127.0.0.1:7447."),
]
TimeoutOption = Annotated[
    float, typer.Option("--timeout", min=0.5, help="Seconds to wait for the command's result.")
]


def _fail(message: str) -> typer.Exit:
    """Print ``error: message`` as one line on stderr; the Exit (status 2) to raise."""
    typer.echo(f"error: {message}", err=True)
    return typer.Exit(2)


def service(
    mavlink: Annotated[
        str | None,
        typer.Option(
            "--mavlink",
            help="MAVLink connection: udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT or a serial "
            "device such as /dev/ttyACM0:921600 (default udpin:127.0.0.1:14550).",
        ),
    ] = None,
    config: Annotated[
        Path | None,
        typer.Option(
            "--config",
            help="JSON/TOML settings: the fields of GatewaySettings (mavlink, stream_rates_hz, "
            "setpoint_rate_hz, [supervisor] limits and geofence, [bus]).",
        ),
    ] = None,
    namespace: Annotated[
        str | None, typer.Option("--namespace", "-n", help="Vehicle namespace to serve.")
    ] = None,
    verbose: Annotated[bool, typer.Option("--verbose", "-v", help="Debug logging.")] = False,
) -> None:
    """MAVLink gateway to ArduPilot with the safety supervisor: publishes vehicle/state,
    vehicle/safety and vehicle/command_result; takes vehicle/command (topic and queryable) and
    planner/trajectory, streaming setpoints only for plans the supervisor accepts."""
    from trustnav_bus import SettingsError, setup_logging
    from trustnav_gateway.service import GatewaySettings, run

    setup_logging(verbose)
    try:
        settings = GatewaySettings.load(
            config, mavlink=mavlink, bus={"namespaces": [namespace] if namespace else None}
        )
    except (SettingsError, ValueError) as error:
        raise _fail(str(error)) from None
    run(settings)


def _node(namespace: str, connect: list[str] | None):
    from trustnav_bus import BusSettings, Node, SettingsError

    overrides: dict = {
        "namespaces": [namespace],
        "listen": [],
        "instance": f"vehicle-cli-{int(time.time() * 1000) % 10_000_000}",
    }
    if connect:
        overrides["connect"] = connect
    try:
        return Node("vehicle_cli", BusSettings.from_flags(**overrides))
    except SettingsError as error:
        raise _fail(str(error)) from None


_ids = itertools.count(int(time.time() * 1000) % 1_000_000_000)


def _send(namespace: str, connect: list[str] | None, timeout: float, **fields) -> dict:
    """Send one VehicleCommand to the gateway's queryable and return the result as a dict."""
    from trustnav_bus import RequestError
    from trustnav_schemas import keys
    from trustnav_schemas.messages import VehicleCommand

    command = VehicleCommand(stamp_ns=time.time_ns(), command_id=next(_ids), source="cli", **fields)
    with _node(namespace, connect) as node:
        if not _gateway_alive(node, namespace, min(timeout, 3.0)):
            return {
                "command_id": command.command_id,
                "accepted": False,
                "result": "NO_GATEWAY",
                "message": f"no vehicle_gateway is alive in namespace {namespace!r}",
            }
        try:
            result = node.request(keys.VEHICLE_COMMAND.at(namespace), command, timeout=timeout)
        except RequestError as error:
            return {
                "command_id": command.command_id,
                "accepted": False,
                "result": "NO_REPLY",
                "message": str(error),
            }
    return result.model_dump(exclude={"stamp_ns"})


def _gateway_alive(node, namespace: str, timeout: float) -> bool:
    """Wait for the gateway's liveliness token. Besides telling a missing gateway apart, the round
    trip lets a just-opened session learn the routes: a query sent at once can miss the queryable
    (seen about one time in three on one machine)."""
    from trustnav_schemas import keys

    expr = f"{keys.ROOT}/{namespace}/{keys.HEALTH_STREAM}/vehicle_gateway/*"
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for reply in node.session.liveliness().get(expr, timeout=0.5):
            if reply.ok is not None:
                return True
        node.wait(0.1)
    return False


def _finish(result: dict) -> None:
    typer.echo(json.dumps(result))
    raise typer.Exit(0 if result.get("accepted") else 1)


@vehicle_app.command("arm")
def arm(
    namespace: NamespaceOption = "uav1",
    connect: ConnectOption = None,
    timeout: TimeoutOption = 10.0,
) -> None:
    """Arm the motors (MAV_CMD_COMPONENT_ARM_DISARM); the autopilot's arming checks apply."""
    _finish(_send(namespace, connect, timeout, action="arm"))


@vehicle_app.command("disarm")
def disarm(
    namespace: NamespaceOption = "uav1",
    connect: ConnectOption = None,
    timeout: TimeoutOption = 10.0,
) -> None:
    """Disarm the motors (refused by the autopilot while flying)."""
    _finish(_send(namespace, connect, timeout, action="disarm"))


@vehicle_app.command("hold")
def hold(
    namespace: NamespaceOption = "uav1",
    connect: ConnectOption = None,
    timeout: TimeoutOption = 10.0,
) -> None:
    """Brake and hold position (GUIDED position hold at the stopping point); plans are ignored
    until `trustnav vehicle mode GUIDED` or a takeoff."""
    _finish(_send(namespace, connect, timeout, action="hold"))


@vehicle_app.command("land")
def land(
    namespace: NamespaceOption = "uav1",
    connect: ConnectOption = None,
    timeout: TimeoutOption = 10.0,
) -> None:
    """Land where the vehicle is (MAV_CMD_NAV_LAND); the autopilot disarms on touchdown."""
    _finish(_send(namespace, connect, timeout, action="land"))


@vehicle_app.command("mode")
def mode(
    name: Annotated[str, typer.Argument(help="Copter mode: GUIDED, LOITER, BRAKE, RTL, LAND, ...")],
    namespace: NamespaceOption = "uav1",
    connect: ConnectOption = None,
    timeout: TimeoutOption = 10.0,
) -> None:
    """Change the flight mode (MAV_CMD_DO_SET_MODE); GUIDED also releases a commanded hold."""
    _finish(_send(namespace, connect, timeout, action="set_mode", mode=name))


@vehicle_app.command("takeoff")
def takeoff(
    altitude: Annotated[
        float, typer.Argument(help="Altitude above home, metres.", min=0.2, max=100)
    ],
    namespace: NamespaceOption = "uav1",
    connect: ConnectOption = None,
    timeout: TimeoutOption = 15.0,
    wait: Annotated[
        bool, typer.Option("--wait/--no-wait", help="Wait until the altitude is reached.")
    ] = True,
) -> None:
    """Take off: GUIDED (if needed), arm (if needed), MAV_CMD_NAV_TAKEOFF; then wait until the
    vehicle is up and the supervisor holds it."""
    result = _send(namespace, connect, timeout, action="takeoff", altitude_m=altitude)
    if result["accepted"] and wait:
        result["altitude_m"] = _wait_for_altitude(namespace, connect, altitude, timeout)
        if result["altitude_m"] is None:
            result["accepted"] = False
            result["message"] += f"; altitude not reached within {timeout} s"
    _finish(result)


def _wait_for_altitude(
    namespace: str, connect: list[str] | None, altitude: float, timeout: float
) -> float | None:
    from trustnav_schemas import keys

    with _node(namespace, connect) as node:
        states = node.subscribe_latest(keys.VEHICLE_STATE.at(namespace))
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and node.running:
            state = states.get(timeout=0.5)
            if state is None:
                continue
            z = state.pose.position[2]
            if (
                not state.landed
                and state.supervisor.startswith("holding")
                and abs(z - altitude) < 0.2
            ):
                return round(z, 3)
    return None


@vehicle_app.command("pattern")
def pattern(
    kind: Annotated[str, typer.Argument(help="line (out and back) or square (counter-clockwise).")],
    size: Annotated[
        float, typer.Option("--size", min=0.2, max=50, help="Side length, metres.")
    ] = 2.0,
    speed: Annotated[
        float,
        typer.Option(
            "--speed", min=0.1, max=5, help="Cruise speed, m/s (first checks fly slowly)."
        ),
    ] = 0.5,
    probe: Annotated[
        bool,
        typer.Option(
            "--probe/--no-probe",
            help="After the hold, send a plan through the geofence "
            "and one with NaN, and report how the gateway refused them.",
        ),
    ] = True,
    namespace: NamespaceOption = "uav1",
    connect: ConnectOption = None,
) -> None:
    """Fly a test pattern from where the vehicle holds, publishing trajectories as the planner
    does (2 s horizon at 10 Hz); stop publishing mid-leg at speed and watch the brake and hold.
    Prints {"rms_error_m", "max_error_m", "hold_after_s", "rejected": [...], ...}."""
    from trustnav_bus import setup_logging
    from trustnav_gateway.pattern import run_pattern

    setup_logging()
    if kind not in ("line", "square"):
        raise _fail(f"pattern must be 'line' or 'square', got {kind!r}")
    with _node(namespace, connect) as node:
        try:
            result = run_pattern(node, namespace, kind, size, speed, probe=probe)
        except RuntimeError as error:
            typer.secho(f"error: {error}", fg="red", err=True)
            raise typer.Exit(1) from None
    typer.echo(json.dumps(result))
