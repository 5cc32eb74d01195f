"""`trustnav record`, `replay` and `dashboard` commands, and the recorder as a service."""

import json
import os
import time
from pathlib import Path
from typing import Annotated

import typer

from trustnav.recording.limits import SpaceLimits

record_app = typer.Typer(
    help="Record the bus to MCAP (native channels + Foxglove views); `record info`, `record recover`.",
    invoke_without_command=True,
)

ConnectOption = Annotated[
    list[str] | None,
    typer.Option("--connect", "-c", help="zenoh endpoint(s), default tcp/127.0.0.1:7447"),
]


MinFreeOption = Annotated[
    float,
    typer.Option(
        "--min-free-mb",
        min=0.0,
        help="[MB] stop recording (the file finished, the recorder degraded) when the disk under "
        "the file has less free",
    ),
]
MaxSizeOption = Annotated[
    float,
    typer.Option(
        "--max-size-mb", help="[MB] stop recording when the file reaches this (0: no cap)"
    ),
]


def _settings(connect: list[str] | None, service: str):
    from trustnav_bus import BusSettings, SettingsError

    overrides = {"instance": f"{service}-{int(time.time() * 1000) % 1_000_000}"}
    if connect:
        overrides["connect"] = connect
    try:
        return BusSettings.from_flags(**overrides)
    except SettingsError as error:
        raise _fail(str(error)) from None


def _check_writable(output: Path) -> None:
    """Refuse an output file whose folder is missing or read-only, before joining the bus."""
    folder = output.parent
    if not folder.is_dir():
        raise _fail(f"cannot write {output}: folder {folder} does not exist")
    if not os.access(folder, os.W_OK):
        raise _fail(f"cannot write {output}: folder {folder} is not writable")


def _fail(message: str) -> typer.Exit:
    typer.secho(f"error: {message}", fg="red", err=True)
    return typer.Exit(2)


@record_app.callback()
def record(
    ctx: typer.Context,
    output: Annotated[
        Path | None, typer.Option("--output", "-o", help="MCAP file to write (must not exist)")
    ] = None,
    key: Annotated[
        list[str] | None,
        typer.Option("--keys", "-k", help="key expression(s) to record, default trustnav/**"),
    ] = None,
    duration: Annotated[
        float, typer.Option("--duration", help="[s] stop after this long (0: until Ctrl-C)")
    ] = 0.0,
    no_foxglove: Annotated[
        bool, typer.Option("--no-foxglove", help="native channels only")
    ] = False,
    min_free_mb: MinFreeOption = SpaceLimits.min_free_mb,
    max_size_mb: MaxSizeOption = SpaceLimits.max_size_mb,
    connect: ConnectOption = None,
) -> None:
    """Record every sample of the chosen keys with its schema, chunked, zstd-compressed and
    flushed every 0.5 s, so a killed recorder loses at most the last second. A disk that fills
    (or the size cap) finishes the file and stops the recording; the recorder says so."""
    if ctx.invoked_subcommand is not None:
        return
    if output is None:
        raise _fail(
            "give the file to write with -o FILE.mcap (or use `record info` / `record recover`)"
        )
    if output.exists():
        raise _fail(f"{output} exists; choose a new file")
    _check_writable(output)
    from trustnav.recording.bus import DEFAULT_PATTERNS
    from trustnav.recording.bus import record as run

    recorder = run(
        output,
        _settings(connect, "recorder"),
        key or DEFAULT_PATTERNS,
        foxglove=not no_foxglove,
        duration_s=duration,
        limits=SpaceLimits(min_free_mb=min_free_mb, max_size_mb=max_size_mb),
    )
    total = sum(recorder.counts.values())
    invalid = sum(recorder.invalid.values())
    typer.echo(
        f"recorded {total} messages on {len(recorder.counts)} keys to {output}"
        + (f"; {invalid} invalid payloads not recorded" if invalid else ""),
        err=True,
    )


@record_app.command("info")
def record_info(
    path: Annotated[Path, typer.Argument(help="MCAP file")],
    as_json: Annotated[bool, typer.Option("--json", help="print one JSON object")] = False,
) -> None:
    """Summarise a recording: channels, schemas, counts, rates, duration (also of a cut-off file)."""
    from mcap.exceptions import McapError

    from trustnav.recording.mcapfile import read

    if not path.is_file():
        raise _fail(f"{path} does not exist")
    try:
        recording = read(path)
    except McapError as error:
        raise _fail(str(error)) from None
    rows = recording.summary()
    times = [m.log_time for m in recording.messages]
    info = {
        "file": str(path),
        "messages": len(recording.messages),
        "duration_s": (max(times) - min(times)) / 1e9 if times else 0.0,
        "truncated": recording.truncated,
        "channels": [
            {
                "topic": r.topic,
                "schema": r.schema,
                "encoding": r.encoding,
                "count": r.count,
                "rate_hz": round(r.rate_hz, 2),
            }
            for r in rows
        ],
    }
    if as_json:
        typer.echo(json.dumps(info))
        return
    typer.echo(
        f"{path}: {info['messages']} messages over {info['duration_s']:.1f} s"
        + (" (TRUNCATED: run `trustnav record recover`)" if recording.truncated else "")
    )
    for r in rows:
        typer.echo(
            f"  {r.topic:45s} {r.schema:28s} {r.encoding:9s} {r.count:7d}  {r.rate_hz:7.2f} Hz"
        )


@record_app.command("recover")
def record_recover(
    path: Annotated[Path, typer.Argument(help="a recording cut off mid-write")],
    output: Annotated[
        Path | None, typer.Option("--output", "-o", help="default: NAME.recovered.mcap")
    ] = None,
) -> None:
    """Rewrite what can be read of a truncated recording as a complete, indexed MCAP."""
    from mcap.exceptions import McapError

    from trustnav.recording.mcapfile import recover

    if not path.is_file():
        raise _fail(f"{path} does not exist")
    target = output or path.with_suffix(".recovered.mcap")
    try:
        recording = recover(path, target)
    except McapError as error:
        raise _fail(str(error)) from None
    except OSError as error:
        raise _fail(f"{error.filename or target}: {error.strerror or error}") from None
    state = f"cut off ({recording.error})" if recording.truncated else "complete"
    typer.echo(f"{path} was {state}: wrote {len(recording.messages)} messages to {target}")


def replay(
    path: Annotated[Path, typer.Argument(help="MCAP recording")],
    rate: Annotated[float, typer.Option("--rate", help="playback speed (1 = recorded pace)")] = 1.0,
    key: Annotated[
        list[str] | None, typer.Option("--keys", "-k", help="only these key expressions")
    ] = None,
    connect: ConnectOption = None,
) -> None:
    """Publish a recording's native channels back onto their keys at recorded pace, so services
    can be re-run on a recorded flight."""
    from mcap.exceptions import McapError

    from trustnav.recording.bus import replay as run

    if not path.is_file():
        raise _fail(f"{path} does not exist")
    if rate <= 0:
        raise _fail("--rate must be positive")
    try:
        sent = run(path, _settings(connect, "replay"), rate=rate, key_filter=key)
    except McapError as error:
        raise _fail(str(error)) from None
    typer.echo(f"replayed {sent} messages from {path}", err=True)


def dashboard(
    host: Annotated[
        str, typer.Option("--host", help="WebSocket address (0.0.0.0 to serve other hosts)")
    ] = "127.0.0.1",
    port: Annotated[int, typer.Option("--port", help="WebSocket port")] = 8765,
    connect: ConnectOption = None,
) -> None:
    """Bridge the bus to a Foxglove WebSocket server: open Foxglove or Lichtblick on
    ws://HOST:PORT and load docs/foxglove_layout.json."""
    from trustnav.recording.bus import dashboard as run

    run(_settings(connect, "dashboard"), host=host, port=port)


def recorder_service(
    output: Annotated[Path, typer.Option("--output", "-o", help="MCAP file to write")] = Path(
        "runs/flight.mcap"
    ),
    min_free_mb: MinFreeOption = SpaceLimits.min_free_mb,
    max_size_mb: MaxSizeOption = SpaceLimits.max_size_mb,
    connect: ConnectOption = None,
) -> None:
    """Record the whole bus to an MCAP file (the recorder that `up` and `demo` run)."""
    from trustnav.recording.bus import record as run

    try:
        output.parent.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise _fail(f"cannot make {output.parent}: {error.strerror or error}") from None
    _check_writable(output)
    if output.exists():
        output = output.with_name(f"{output.stem}-{time.strftime('%Y%m%d-%H%M%S')}{output.suffix}")
    run(
        output,
        _settings(connect, "recorder"),
        limits=SpaceLimits(min_free_mb=min_free_mb, max_size_mb=max_size_mb),
    )
