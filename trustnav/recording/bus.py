"""The recorder, replayer and dashboard bridge as bus participants.

Zenoh callbacks only queue samples; decoding, file writing and Foxglove logging happen on the
caller's thread, so a slow disk never stalls the session.
"""

import json
import logging
import queue
import shutil
import time
from pathlib import Path

import zenoh

from trustnav.recording.foxglove_view import views
from trustnav.recording.limits import SpaceLimits
from trustnav.recording.mcapfile import McapRecorder, read
from trustnav_bus import BusSettings, Node
from trustnav_schemas import codec, keys

log = logging.getLogger(__name__)

DEFAULT_PATTERNS = (f"{keys.ROOT}/**",)


def _subscribe(node: Node, patterns: tuple[str, ...] | list[str], inbox: queue.Queue) -> list:
    def on_sample(sample: zenoh.Sample) -> None:
        try:
            inbox.put_nowait((str(sample.key_expr), sample.payload, time.time_ns()))
        except queue.Full:
            node.stats.dropped(str(sample.key_expr))

    return [node.session.declare_subscriber(pattern, on_sample) for pattern in patterns]


def record(
    path: Path,
    settings: BusSettings,
    patterns: tuple[str, ...] | list[str] = DEFAULT_PATTERNS,
    *,
    foxglove: bool = True,
    duration_s: float = 0.0,
    limits: SpaceLimits | None = None,
) -> McapRecorder:
    """Record ``patterns`` into ``path`` until stopped (SIGINT/SIGTERM) or ``duration_s`` passes.

    When the disk fills (``limits``) or a write fails, the file is finished and recording stops,
    but the recorder stays on the bus, degraded, with the reason in its status and every sample
    it no longer writes counted (``not_recorded``): a full disk loses nothing already recorded
    and is visible on the dashboards."""
    limits = limits or SpaceLimits()
    inbox: queue.Queue = queue.Queue(maxsize=4096)
    recorder = McapRecorder(path, foxglove=foxglove)
    started = time.monotonic()
    writing, next_check = True, started
    with Node("recorder", settings) as node:
        node.stats.note("file", str(path))
        subscribers = _subscribe(node, patterns, inbox)
        try:
            while node.running and not (duration_s and time.monotonic() - started >= duration_s):
                if writing and time.monotonic() >= next_check:
                    next_check = time.monotonic() + limits.check_period_s
                    free = shutil.disk_usage(path.parent).free
                    problem = limits.problem(free, recorder.size_bytes, path.parent)
                    if problem:
                        _stop_writing(recorder, node, path, problem)
                        writing = False
                try:
                    sample = inbox.get(timeout=0.2)
                except queue.Empty:
                    sample = None
                if not writing:
                    if sample is not None:
                        node.stats.count("not_recorded")
                    continue
                try:
                    if sample is None:
                        recorder.maybe_flush()
                    else:
                        _write(recorder, node, *sample)
                except OSError as error:
                    _stop_writing(recorder, node, path, f"writing {path} failed: {error}")
                    writing = False
        finally:
            for subscriber in subscribers:
                subscriber.undeclare()
            if writing:
                _finish(recorder, path)
    log.info("recorded %d messages to %s", sum(recorder.counts.values()), path)
    return recorder


def _write(recorder: McapRecorder, node: Node, key: str, payload, received_ns: int) -> None:
    """Record one sample and count it (or its refusal) in the node's stats."""
    if recorder.write(key, payload.to_bytes(), received_ns):
        node.stats.message(key, "in")
    else:
        node.stats.decode_error(key, "not a valid message of its key: not recorded")


def _stop_writing(recorder: McapRecorder, node: Node, path: Path, reason: str) -> None:
    """Finish the file and say why recording stopped (log, status, counter)."""
    kept = sum(recorder.counts.values())
    message = f"recording stopped: {reason}; the {kept} messages recorded are kept in {path}"
    log.error(message)
    node.stats.error(message)
    node.stats.set_state("degraded")
    node.stats.note("recording", f"stopped: {reason}")
    node.stats.count("recording_stopped")
    _finish(recorder, path)


def _finish(recorder: McapRecorder, path: Path) -> None:
    """Close the file with its summary; if even that cannot be written, say how to read it."""
    try:
        recorder.close()
    except OSError as error:
        log.error(
            "could not finish %s (%s): `trustnav record recover %s -o OUT.mcap` reads what it holds",
            path,
            error,
            path,
        )


def replay(
    path: Path, settings: BusSettings, *, rate: float = 1.0, key_filter: list[str] | None = None
) -> int:
    """Publish the native channels of a recording back onto their keys at ``rate`` x recorded pace."""
    if rate <= 0:
        raise ValueError("rate must be positive")
    rows = read(path).native_messages()
    if key_filter:
        rows = [
            row
            for row in rows
            if any(zenoh.KeyExpr(row[0]).intersects(zenoh.KeyExpr(k)) for k in key_filter)
        ]
    if not rows:
        return 0
    sent = 0
    with Node("replay", settings) as node:
        publishers = {}
        node.wait(0.5)  # let subscribers' routes reach us before the first sample
        start_wall = time.monotonic()
        start_log = rows[0][1].log_time
        for key, message in rows:
            if not node.running:
                break
            due = start_wall + (message.log_time - start_log) / 1e9 / rate
            delay = due - time.monotonic()
            if delay > 0 and node.wait(delay):
                break
            if key not in publishers:
                publishers[key] = node.publisher(keys.resolve(key))
            publishers[key].put_raw(message.data)
            sent += 1
        node.wait(0.2)
    return sent


def dashboard(
    settings: BusSettings,
    *,
    host: str = "127.0.0.1",
    port: int = 8765,
    patterns: tuple[str, ...] | list[str] = DEFAULT_PATTERNS,
) -> None:
    """Bridge the bus to a Foxglove WebSocket server until stopped."""
    import foxglove

    context = foxglove.Context()
    server = foxglove.start_server(name="trustnav", host=host, port=port, context=context)
    channels: dict[tuple[str, str], foxglove.Channel] = {}

    def channel(topic: str, message) -> foxglove.Channel:
        kind = "json" if message is None else "protobuf"
        if (topic, kind) not in channels:
            if message is None:
                channels[(topic, kind)] = foxglove.Channel(
                    topic, message_encoding="json", context=context
                )
            else:
                schema = message.get_schema()
                channels[(topic, kind)] = foxglove.Channel(
                    topic, schema=schema, message_encoding="protobuf", context=context
                )
        return channels[(topic, kind)]

    inbox: queue.Queue = queue.Queue(maxsize=256)
    log.info("Foxglove WebSocket server on ws://%s:%d", host, port)
    with Node("dashboard", settings) as node:
        subscribers = _subscribe(node, patterns, inbox)
        try:
            while node.running:
                try:
                    key, payload, received = inbox.get(timeout=0.2)
                except queue.Empty:
                    continue
                try:
                    message = codec.decode(payload.to_bytes(), keys.resolve(key).type)
                except (ValueError, codec.DecodeError) as error:
                    node.stats.decode_error(key, str(error))
                    continue
                node.stats.message(key, "in")
                for view in views(key, message):
                    data = (
                        view.message.encode()
                        if view.message is not None
                        else json.dumps(view.json).encode()
                    )
                    channel(view.topic, view.message).log(data, log_time=received)
        finally:
            for subscriber in subscribers:
                subscriber.undeclare()
            server.stop()
