"""What `trustnav keys`, `echo` and `pub` do, as functions over an open zenoh session.

Like `ros2 topic`: list live service instances (liveliness) and the keys carrying traffic with
their rates; print decoded messages with arrays summarised; publish a validated message.
"""

import threading
import time
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import zenoh

from trustnav_schemas import codec, keys
from trustnav_schemas.messages import Message


@dataclass
class KeyTraffic:
    key: str
    type: str
    count: int
    rate_hz: float
    bytes_per_s: float
    decode_errors: int


def live_instances(session: zenoh.Session, timeout: float = 1.0) -> list[tuple[str, str, str]]:
    """(namespace, service, instance) of every liveliness token under trustnav/."""
    found = set()
    for reply in session.liveliness().get(
        f"{keys.ROOT}/*/{keys.HEALTH_STREAM}/**", timeout=timeout
    ):
        if reply.ok is not None:
            parsed = keys.parse_health_token(str(reply.ok.key_expr))
            if parsed:
                found.add(parsed)
    return sorted(found)


def key_traffic(
    session: zenoh.Session, duration_s: float, pattern: str = f"{keys.ROOT}/**"
) -> list[KeyTraffic]:
    """Listen to ``pattern`` for ``duration_s`` and report each key's type, rate and bandwidth."""
    lock = threading.Lock()
    counts: dict[str, int] = defaultdict(int)
    sizes: dict[str, int] = defaultdict(int)
    payloads: dict[str, bytes] = {}

    def on_sample(sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        with lock:
            counts[key] += 1
            sizes[key] += len(sample.payload)
            payloads.setdefault(key, sample.payload)

    subscriber = session.declare_subscriber(pattern, on_sample)
    time.sleep(duration_s)
    subscriber.undeclare()
    rows = []
    for key in sorted(counts):
        errors = 0
        try:
            type_name = keys.resolve(key).type.schema_name
            try:
                codec.decode(payloads[key].to_bytes(), keys.resolve(key).type)
            except codec.DecodeError:
                errors = 1
        except ValueError:
            type_name = "?"
        rows.append(
            KeyTraffic(
                key,
                type_name,
                counts[key],
                counts[key] / duration_s,
                sizes[key] / duration_s,
                errors,
            )
        )
    return rows


def summarise(value: Any) -> Any:
    """A message dump with each array replaced by {shape, dtype, min, max} (NaN-aware)."""
    if isinstance(value, np.ndarray):
        summary: dict[str, Any] = {"shape": list(value.shape), "dtype": value.dtype.name}
        if value.size and value.dtype.kind in "biuf":
            finite = value[np.isfinite(value)] if value.dtype.kind == "f" else value
            summary["min"] = float(finite.min()) if finite.size else None
            summary["max"] = float(finite.max()) if finite.size else None
            if value.dtype.kind == "f":
                summary["nan"] = int(np.isnan(value).sum())
        return summary
    if isinstance(value, dict):
        return {k: summarise(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [summarise(v) for v in value]
    if isinstance(value, float) and not np.isfinite(value):
        return str(value)
    return value


def message_summary(message: Message) -> dict[str, Any]:
    return {"type": message.schema_name, **summarise(message.model_dump(mode="python"))}


def echo(
    session: zenoh.Session,
    pattern: str,
    on_message: Callable[[str, Message | None, str | None], bool],
    stop: threading.Event,
) -> None:
    """Call ``on_message(key, message, error)`` for each sample on ``pattern`` until it returns
    False or ``stop`` is set. Decoding happens here, not in the zenoh callback."""
    inbox: list[zenoh.Sample] = []
    cond = threading.Condition()

    def on_sample(sample: zenoh.Sample) -> None:
        with cond:
            inbox.append(sample)
            cond.notify()

    subscriber = session.declare_subscriber(pattern, on_sample)
    try:
        while not stop.is_set():
            with cond:
                if not inbox:
                    cond.wait(0.2)
                batch, inbox[:] = list(inbox), []
            for sample in batch:
                key = str(sample.key_expr)
                try:
                    message_type = keys.resolve(key).type
                    message = codec.decode(sample.payload.to_bytes(), message_type)
                except (ValueError, codec.DecodeError) as error:
                    if not on_message(key, None, str(error)):
                        return
                    continue
                if not on_message(key, message, None):
                    return
    finally:
        subscriber.undeclare()
