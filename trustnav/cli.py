"""The `trustnav` command line: one entry point for every service, tool and check.

Safe to import: commands import what they need when they run. Commands contributed by installed
packages (sim, dataset, vehicle, train/eval/bench targets, services) are found by entry points.
"""

import json
import logging
import sys
import threading
import time
from pathlib import Path
from typing import Annotated

import typer

from trustnav import plugins

app = typer.Typer(
    name="trustnav",
    help="trustnav: navigation backend for drones that must fly where their sensors lie.\n\n"
    "`trustnav demo` flies the whole stack in the simulated warehouse; `trustnav up` runs the "
    "router and the services; "
    "`trustnav keys`, `echo` and `pub` inspect a running bus.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)
schemas_app = typer.Typer(
    help="The message contract: export its JSON Schemas.", no_args_is_help=True
)
service_app = typer.Typer(
    help="Run one service in the foreground (what a container runs).", no_args_is_help=True
)
bench_app = typer.Typer(
    help="Benchmarks: each prints one JSON object with --json.", no_args_is_help=True
)
train_app = typer.Typer(help="Train the networks on a dataset.", no_args_is_help=True)
eval_app = typer.Typer(
    help="Evaluate against the simulated world's ground truth.", no_args_is_help=True
)
app.add_typer(schemas_app, name="schemas")
app.add_typer(service_app, name="service")
app.add_typer(bench_app, name="bench")
app.add_typer(train_app, name="train")
app.add_typer(eval_app, name="eval")

log = logging.getLogger("trustnav")

ConnectOption = Annotated[
    list[str] | None,
    typer.Option(
        "--connect", "-c", help="zenoh endpoint(s) to connect to (default tcp/127.0.0.1:7447)"
    ),
]
ModeOption = Annotated[
    str | None, typer.Option("--mode", help="zenoh mode: client (default) or peer")
]


@app.callback()
def _main(
    log_level: Annotated[
        str, typer.Option("--log-level", help="debug, info, warning or error")
    ] = "info",
) -> None:
    logging.basicConfig(
        level=getattr(logging, log_level.upper(), logging.INFO),
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
        stream=sys.stderr,
    )


def _fail(message: str, code: int = 2) -> typer.Exit:
    typer.secho(f"error: {message}", fg="red", err=True)
    return typer.Exit(code)


def _bus(connect: list[str] | None, mode: str | None, instance: str):
    from trustnav_bus import BusSettings, SettingsError

    # Command-line tools are clients: they reach everything through the router, open no port.
    overrides = {"instance": instance, "listen": [], "mode": mode or "client"}
    if connect:
        overrides["connect"] = connect
    try:
        return BusSettings.from_flags(**overrides)
    except SettingsError as error:
        raise _fail(str(error)) from None


def _open_session(connect: list[str] | None, mode: str | None, name: str):
    import zenoh

    settings = _bus(connect, mode, f"{name}-{int(time.time() * 1000) % 1_000_000}")
    try:
        return zenoh.open(settings.zenoh())
    except Exception as error:
        raise _fail(
            f"cannot open a zenoh session ({', '.join(settings.connect)}): {error}"
        ) from None


# ------------------------------------------------------------------------------------------
# Contract


@schemas_app.command("export")
def schemas_export(
    directory: Annotated[Path, typer.Argument(help="where to write <name>.schema.json files")],
) -> None:
    """Write one JSON Schema file per message type (name, version and encoding included)."""
    from trustnav_schemas.codec import json_schema
    from trustnav_schemas.messages import MESSAGE_TYPES

    try:
        directory.mkdir(parents=True, exist_ok=True)
        for name, cls in MESSAGE_TYPES.items():
            path = directory / f"{name}.schema.json"
            path.write_text(json.dumps(json_schema(cls), indent=2) + "\n")
            typer.echo(f"{path}  (v{cls.schema_version})")
    except OSError as error:
        raise _fail(f"cannot write schemas to {directory}: {error.strerror or error}") from None


# ------------------------------------------------------------------------------------------
# Running


@app.command()
def router(
    listen: Annotated[
        list[str] | None, typer.Option("--listen", help="endpoint(s), default tcp/127.0.0.1:7447")
    ] = None,
    config: Annotated[
        Path | None, typer.Option("--config", help="zenoh JSON5 config (access control, auth)")
    ] = None,
) -> None:
    """Run a zenoh router (a Python session in router mode) until Ctrl-C."""
    from trustnav_bus.router import serve
    from trustnav_bus.settings import DEFAULT_ROUTER, SettingsError

    try:
        serve(listen or [DEFAULT_ROUTER], config)
    except SettingsError as error:
        raise _fail(str(error)) from None


#: the services `trustnav up` starts when neither a config nor --service names them
DEFAULT_STACK = ("sim_vehicle", "vehicle_gateway", "reliability", "mapping", "planner")


@app.command()
def up(
    config: Annotated[
        Path | None, typer.Option("--config", help="TOML/JSON: [router], [[services]] (see docs)")
    ] = None,
    service: Annotated[
        list[str] | None, typer.Option("--service", "-s", help="service to run (repeatable)")
    ] = None,
    no_router: Annotated[
        bool, typer.Option("--no-router", help="do not start a router (one runs elsewhere)")
    ] = False,
    listen: Annotated[
        str | None, typer.Option("--listen", help="router endpoint, default tcp/127.0.0.1:7447")
    ] = None,
    log_dir: Annotated[
        Path | None, typer.Option("--log-dir", help="write each process's output to DIR/NAME.log")
    ] = None,
) -> None:
    """Start a zenoh router and the services as separate processes; Ctrl-C stops them all.

    Crashed processes are restarted with exponential backoff. Without --config or --service, runs
    the installed services of the default stack.
    """
    import os

    from trustnav.launcher import Launcher, ServiceEntry, UpConfig
    from trustnav_bus import SettingsError

    try:
        up_config = UpConfig.from_file(config) if config else UpConfig()
    except SettingsError as error:
        raise _fail(str(error)) from None
    if log_dir is not None:
        try:
            log_dir.mkdir(parents=True, exist_ok=True)
        except OSError as error:
            raise _fail(f"--log-dir {log_dir}: {error.strerror or error}") from None
    installed = plugins.service_names()
    if service:
        unknown = [s for s in service if s not in installed]
        if unknown:
            raise _fail(f"unknown service(s) {unknown}; installed: {installed}")
        up_config.services = [ServiceEntry(name=s) for s in service]
    elif not up_config.services:
        up_config.services = [ServiceEntry(name=s) for s in DEFAULT_STACK if s in installed]
        missing = [s for s in DEFAULT_STACK if s not in installed]
        if missing:
            log.warning("not installed, not started: %s", ", ".join(missing))
    if no_router:
        up_config.router.enabled = False
    env = dict(os.environ)
    if listen:
        up_config.router.listen = [listen]
        env.setdefault("TRUSTNAV_BUS_CONNECT", json.dumps([listen]))
    names = ", ".join(["router"] * up_config.router.enabled + [s.name for s in up_config.services])
    typer.secho(f"trustnav up: {names} (Ctrl-C to stop)", err=True, fg="green")
    Launcher(up_config, env=env, log_dir=log_dir).run()


def _register_services() -> None:
    for plugin in plugins.plugins(plugins.GROUP_SERVICES):
        _register(service_app, plugin, f"Run the {plugin.name} service.")


def _register(group: typer.Typer, plugin: plugins.Plugin, help_text: str) -> None:
    if plugin.obj is not None:
        group.command(plugin.name)(plugin.obj)
        return

    def unavailable() -> None:
        raise _fail(f"{plugin.name} is unavailable: {plugin.target}: {plugin.error}")

    unavailable.__doc__ = f"{help_text} (unavailable here: {plugin.error})"
    group.command(plugin.name)(unavailable)


def _point(text: str | None, name: str) -> tuple[float, float, float] | None:
    if text is None:
        return None
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 3:
        raise _fail(f"{name} must be x,y,z in metres, got {text!r}")
    return values


@app.command()
def demo(
    scene: Annotated[
        Path | None, typer.Option("--scene", help="scene JSON (start/goal from its fields)")
    ] = None,
    start: Annotated[
        str | None, typer.Option("--start", help="x,y,z [m] world ENU; overrides the scene's")
    ] = None,
    goal: Annotated[
        str | None, typer.Option("--goal", help="x,y,z [m] world ENU; overrides the scene's")
    ] = None,
    seed: Annotated[int, typer.Option("--seed", help="seed of the generated demo hall")] = 0,
    out: Annotated[
        Path | None, typer.Option("--out", help="run folder (default runs/<time>)")
    ] = None,
    vehicles: Annotated[
        int, typer.Option("--vehicles", min=1, max=4, help="vehicles flying at once")
    ] = 1,
    timeout: Annotated[
        float, typer.Option("--timeout", help="[s] give up on the goal after this long")
    ] = 240.0,
    camera_rate: Annotated[
        float, typer.Option("--camera-rate", help="[Hz] simulated camera rate")
    ] = 8.0,
    kill: Annotated[
        list[str] | None,
        typer.Option(
            "--kill", help="SERVICE@SECONDS: kill a service mid-flight (resilience check)"
        ),
    ] = None,
    min_free_gb: Annotated[
        float,
        typer.Option(
            "--min-free-gb",
            help="refuse to fly with less disk free than this for the recording (0: no check)",
        ),
    ] = 2.0,
) -> None:
    """Fly the whole stack through a simulated warehouse with glass and mirrors: router, sim vehicle,
    sim camera, reliability, mapping, planner, gateway and recorder as separate processes; arm, take
    off, fly to the goal by receding-horizon replanning, land; write flight.mcap, summary.json and
    report.png into the run folder."""
    from trustnav.demo.run import DemoConfig, DemoError, run_demo
    from trustnav_sim.scene import SceneError

    kills = []
    for item in kill or []:
        service, _, after = item.partition("@")
        try:
            kills.append((service, float(after)))
        except ValueError:
            raise _fail(f"--kill takes SERVICE@SECONDS, got {item!r}") from None
    config = DemoConfig(
        scene_file=scene,
        seed=seed,
        start=_point(start, "--start"),
        goal=_point(goal, "--goal"),
        out_dir=out,
        vehicles=vehicles,
        timeout_s=timeout,
        camera_rate_hz=camera_rate,
        kill=kills,
        min_free_gb=min_free_gb,
    )
    try:
        summaries = run_demo(config, progress=lambda text: typer.secho(text, err=True, fg="cyan"))
    except SceneError as error:  # --scene: a bad input, before anything started
        raise _fail(str(error)) from None
    except DemoError as error:
        raise _fail(str(error), code=1) from None
    for s in summaries:
        typer.echo(
            f"{s['namespace']}: {'reached' if s['reached'] else 'NOT REACHED'}, "
            f"{'CONTACT with true geometry' if s['contact'] else 'no contact'}, "
            f"min clearance {s['min_clearance_m']:.2f} m, path {s['path_length_m']:.1f} m, "
            f"flight {s['flight_time_s']:.0f} s, replanning {s['replan_hz']:.1f} Hz"
        )
        for service, info in s["services"].items():
            latency = ", ".join(f"{k} p50 {v['p50']:.0f} ms" for k, v in info["latency_ms"].items())
            typer.echo(f"    {service:16s} {latency}")
    if not all(s["reached"] and not s["contact"] for s in summaries):
        raise typer.Exit(1)


# ------------------------------------------------------------------------------------------
# Introspection


@app.command("keys")
def keys_command(
    duration: Annotated[
        float, typer.Option("--duration", "-d", help="[s] how long to measure rates")
    ] = 2.0,
    as_json: Annotated[bool, typer.Option("--json", help="print one JSON object")] = False,
    connect: ConnectOption = None,
    mode: ModeOption = None,
) -> None:
    """List live service instances (liveliness) and the keys carrying traffic, with rates."""
    from trustnav.introspect import key_traffic, live_instances

    with _open_session(connect, mode, "keys") as session:
        time.sleep(0.3)  # let routes to the other sessions settle
        instances = live_instances(session)
        traffic = key_traffic(session, duration)
    if as_json:
        typer.echo(
            json.dumps(
                {
                    "instances": [
                        {"namespace": n, "service": s, "instance": i} for n, s, i in instances
                    ],
                    "keys": [t.__dict__ for t in traffic],
                }
            )
        )
        return
    from rich.console import Console
    from rich.table import Table

    console = Console()
    table = Table(title="service instances (liveliness)")
    for column in ("namespace", "service", "instance"):
        table.add_column(column)
    for row in instances:
        table.add_row(*row)
    console.print(table)
    table = Table(title=f"keys (over {duration:.1f} s)")
    for column in ("key", "type", "rate Hz", "kB/s"):
        table.add_column(column)
    for t in traffic:
        table.add_row(t.key, t.type, f"{t.rate_hz:.1f}", f"{t.bytes_per_s / 1e3:.1f}")
    console.print(table)


@app.command()
def echo(
    key: Annotated[
        str,
        typer.Argument(help="key expression, e.g. trustnav/uav1/vehicle/state (wildcards allowed)"),
    ],
    once: Annotated[bool, typer.Option("--once", help="print one message and exit")] = False,
    count: Annotated[
        int, typer.Option("--count", "-n", help="exit after N messages (0: never)")
    ] = 0,
    as_json: Annotated[bool, typer.Option("--json", help="one JSON object per line")] = False,
    full: Annotated[
        bool, typer.Option("--full", help="print arrays in full instead of summarised")
    ] = False,
    timeout: Annotated[
        float,
        typer.Option("--timeout", help="[s] give up after this long without a message (0: never)"),
    ] = 0.0,
    connect: ConnectOption = None,
    mode: ModeOption = None,
) -> None:
    """Print decoded messages; arrays are summarised as shape, dtype, min and max."""
    from trustnav.introspect import echo as run_echo
    from trustnav.introspect import message_summary
    from trustnav_schemas.codec import to_json

    limit = 1 if once else count
    seen = [0]
    last = [time.monotonic()]
    stop = threading.Event()

    def show(key_expr: str, message, error: str | None) -> bool:
        last[0] = time.monotonic()
        if error is not None:
            typer.secho(f"{key_expr}: undecodable: {error}", fg="yellow", err=True)
            return True
        if full:
            text = to_json(message)
            body = json.loads(text)
        else:
            body = message_summary(message)
        if as_json:
            typer.echo(json.dumps({"key": key_expr, "message": body}))
        else:
            typer.secho(f"--- {key_expr} [{message.schema_name}]", fg="cyan")
            typer.echo(json.dumps(body, indent=2))
        seen[0] += 1
        return not (limit and seen[0] >= limit)

    def watchdog() -> None:
        while not stop.wait(0.2):
            if timeout and time.monotonic() - last[0] > timeout:
                stop.set()

    with _open_session(connect, mode, "echo") as session:
        threading.Thread(target=watchdog, daemon=True).start()
        try:
            run_echo(session, key, show, stop)
        except KeyboardInterrupt:
            pass
        finally:
            stop.set()
    if timeout and limit and seen[0] < limit:
        raise _fail(f"no message on {key} within {timeout} s", code=1)


@app.command()
def pub(
    key: Annotated[str, typer.Argument(help="concrete key, e.g. trustnav/uav1/planner/goal")],
    json_text: Annotated[
        str | None, typer.Option("--json", help="the message as JSON (arrays as nested lists)")
    ] = None,
    example: Annotated[
        bool,
        typer.Option("--example", help="print a valid example message of the key's type and exit"),
    ] = False,
    rate: Annotated[float, typer.Option("--rate", help="[Hz] publish repeatedly (0: once)")] = 0.0,
    count: Annotated[
        int, typer.Option("--count", "-n", help="with --rate: stop after N (0: until Ctrl-C)")
    ] = 0,
    keep_stamp: Annotated[
        bool, typer.Option("--keep-stamp", help="keep stamp_ns as given (default: set to now)")
    ] = False,
    connect: ConnectOption = None,
    mode: ModeOption = None,
) -> None:
    """Validate and publish a message (`--example` shows one to start from)."""
    from trustnav_bus import Node
    from trustnav_schemas import codec
    from trustnav_schemas import keys as keymod

    try:
        resolved = keymod.resolve(key)
    except ValueError as error:
        raise _fail(str(error)) from None
    if example:
        typer.echo(codec.to_json(resolved.type.example(), indent=2))
        return
    if json_text is None:
        raise _fail("give the message with --json '{...}' (see --example)")
    try:
        data = json.loads(json_text)
    except json.JSONDecodeError as error:
        raise _fail(f"--json is not JSON: {error}") from None
    if isinstance(data, dict) and "stamp_ns" not in data:
        data["stamp_ns"] = time.time_ns()
    try:
        message = codec.from_json(json.dumps(data), resolved.type)
    except codec.DecodeError as error:
        raise _fail(str(error)) from None
    settings = _bus(connect, mode, f"pub-{int(time.time() * 1000) % 1_000_000}")
    with Node("cli", settings, handle_signals=True) as node:
        publisher = node.publisher(resolved)
        node.wait(0.5)  # let the subscription routes settle so the first message is not lost
        sent = 0
        while node.running:
            if not keep_stamp:
                message = message.model_copy(update={"stamp_ns": time.time_ns()})
            publisher.put(message)
            sent += 1
            if rate <= 0 or (count and sent >= count):
                break
            node.wait(1.0 / rate)
        node.wait(0.2)
    typer.echo(f"published {sent} {resolved.type.schema_name} on {resolved.expr}", err=True)


# ------------------------------------------------------------------------------------------
# Benchmarks


@bench_app.command("bus")
def bench_bus(
    as_json: Annotated[bool, typer.Option("--json", help="print one JSON object")] = False,
    small: Annotated[int, typer.Option("--small", help="1 KB messages per phase")] = 2000,
    frames: Annotated[int, typer.Option("--frames", help="640x480 frames per phase")] = 300,
) -> None:
    """Latency (p50, p99) and throughput of a 1 KB message and a 640x480 RgbdFrame between two
    processes on loopback, encode and decode included."""
    from trustnav.bench_bus import run

    result = run(small=small, frames=frames)
    if as_json:
        typer.echo(json.dumps(result))
        return
    for kind, stats in result.items():
        typer.echo(
            f"{kind:>6}: p50 {stats['p50_ms']:.3f} ms  p99 {stats['p99_ms']:.3f} ms  {stats['msgs_per_s']:.0f} msg/s"
        )


def _register_recording() -> None:
    from trustnav.recording import cli as recording

    app.add_typer(recording.record_app, name="record")
    app.command("replay")(recording.replay)
    app.command("dashboard")(recording.dashboard)


def _register_plugins() -> None:
    for group, target in (
        (plugins.GROUP_TRAIN, train_app),
        (plugins.GROUP_EVAL, eval_app),
        (plugins.GROUP_BENCH, bench_app),
    ):
        for plugin in plugins.plugins(group):
            _register(target, plugin, f"{plugin.name}")
    _register_services()
    for plugin in plugins.plugins(plugins.GROUP_APPS):
        if plugin.obj is not None:
            app.add_typer(plugin.obj, name=plugin.name)
        else:
            _register(app, plugin, f"{plugin.name} commands")


_register_recording()
_register_plugins()


def main() -> None:
    app()
