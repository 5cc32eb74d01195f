"""MCAP files of the bus: writing (native + Foxglove channels), reading, recovering, summarising.

Native channels carry the exact bus payloads (message encoding "msgpack", schema = the message
type's JSON Schema), so a recording describes itself and replays byte for byte. Foxglove channels
(protobuf and JSON) carry the views of `foxglove_view`, so Foxglove or Lichtblick show the flight.
"""

import json
import logging
import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

from mcap.exceptions import EndOfFile, McapError
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from trustnav.recording.foxglove_view import views
from trustnav_schemas import codec, keys
from trustnav_schemas.messages import MESSAGE_TYPES

log = logging.getLogger(__name__)

NATIVE_ENCODING = "msgpack"
LIBRARY = "trustnav"


class McapRecorder:
    """Appends bus samples to an MCAP file, flushing a finished chunk every ``flush_period_s``.

    A recorder killed outright loses at most the samples since the last flush; `recover` reads
    the rest back from the truncated file.
    """

    def __init__(
        self,
        output: Path | BinaryIO,
        *,
        foxglove: bool = True,
        flush_period_s: float = 0.5,
        chunk_size: int = 4 << 20,
    ):
        self._stream = open(output, "wb") if isinstance(output, str | Path) else output  # noqa: SIM115
        self._writer = Writer(self._stream, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library=LIBRARY)
        self._foxglove = foxglove
        self._flush_period_s = flush_period_s
        self._last_flush = time.monotonic()
        self._schemas: dict[tuple[str, str], int] = {}
        self._channels: dict[tuple[str, str], int] = {}
        self._sequence: dict[int, int] = defaultdict(int)
        self.counts: dict[str, int] = defaultdict(int)
        self.invalid: dict[str, int] = defaultdict(int)
        self._closed = False

    def _schema(self, name: str, encoding: str, data: bytes) -> int:
        key = (name, encoding)
        if key not in self._schemas:
            self._schemas[key] = self._writer.register_schema(
                name=name, encoding=encoding, data=data
            )
        return self._schemas[key]

    def _channel(self, topic: str, encoding: str, schema_id: int) -> int:
        key = (topic, encoding)
        if key not in self._channels:
            self._channels[key] = self._writer.register_channel(
                topic=topic, message_encoding=encoding, schema_id=schema_id
            )
        return self._channels[key]

    def _add(self, channel_id: int, log_time: int, publish_time: int, data: bytes) -> None:
        self._sequence[channel_id] += 1
        self._writer.add_message(
            channel_id=channel_id,
            log_time=log_time,
            publish_time=publish_time,
            data=data,
            sequence=self._sequence[channel_id],
        )

    def write(self, key_expr: str, payload: bytes, log_time_ns: int) -> bool:
        """Record one sample; False (counted, not written) when it is not a valid message of its key."""
        try:
            message_type = keys.resolve(key_expr).type
            message = codec.decode(payload, message_type)
        except (ValueError, codec.DecodeError) as error:
            self.invalid[key_expr] += 1
            log.debug("not recorded: %s: %s", key_expr, error)
            return False
        schema_id = self._schema(
            message_type.schema_name,
            "jsonschema",
            json.dumps(codec.json_schema(message_type)).encode(),
        )
        channel_id = self._channel(key_expr, NATIVE_ENCODING, schema_id)
        self._add(channel_id, log_time_ns, message.stamp_ns, payload)
        self.counts[key_expr] += 1
        if self._foxglove:
            for view in views(key_expr, message):
                if view.message is not None:
                    schema = view.message.get_schema()
                    channel_id = self._channel(
                        view.topic,
                        "protobuf",
                        self._schema(schema.name, schema.encoding, schema.data),
                    )
                    data = view.message.encode()
                else:
                    channel_id = self._channel(view.topic, "json", 0)
                    data = json.dumps(view.json).encode()
                self._add(channel_id, log_time_ns, message.stamp_ns, data)
        self.maybe_flush()
        return True

    @property
    def size_bytes(self) -> int:
        """Bytes handed to the file so far (the chunk in progress not yet included)."""
        return self._stream.tell()

    def maybe_flush(self) -> None:
        if time.monotonic() - self._last_flush >= self._flush_period_s:
            self.flush()

    def flush(self) -> None:
        """Finish the chunk in progress and push everything to the file."""
        self._writer.flush()
        self._last_flush = time.monotonic()

    def close(self) -> None:
        """Write the summary (indexes, statistics) and close the file."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()
        finally:
            self._stream.close()


@dataclass
class ChannelSummary:
    topic: str
    schema: str
    encoding: str
    count: int = 0
    first_ns: int | None = None
    last_ns: int | None = None

    @property
    def rate_hz(self) -> float:
        if self.count < 2 or self.first_ns is None or self.last_ns == self.first_ns:
            return 0.0
        return (self.count - 1) / ((self.last_ns - self.first_ns) / 1e9)


@dataclass
class Recording:
    """Everything readable from an MCAP file, complete or truncated."""

    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    messages: list[Message] = field(default_factory=list)
    truncated: bool = False
    error: str | None = None

    def summary(self) -> list[ChannelSummary]:
        table: dict[int, ChannelSummary] = {}
        for channel_id, channel in self.channels.items():
            schema = self.schemas.get(channel.schema_id)
            table[channel_id] = ChannelSummary(
                channel.topic, schema.name if schema else "", channel.message_encoding
            )
        for message in self.messages:
            row = table[message.channel_id]
            row.count += 1
            row.first_ns = (
                message.log_time if row.first_ns is None else min(row.first_ns, message.log_time)
            )
            row.last_ns = (
                message.log_time if row.last_ns is None else max(row.last_ns, message.log_time)
            )
        return sorted(table.values(), key=lambda r: r.topic)

    def native_messages(self) -> list[tuple[str, Message]]:
        """(key, message) of the trustnav channels in log-time order."""
        native = {
            cid: ch.topic
            for cid, ch in self.channels.items()
            if ch.message_encoding == NATIVE_ENCODING
            and self.schemas.get(ch.schema_id) is not None
            and self.schemas[ch.schema_id].name in MESSAGE_TYPES
        }
        rows = [(native[m.channel_id], m) for m in self.messages if m.channel_id in native]
        rows.sort(key=lambda row: row[1].log_time)
        return rows


def read(path: Path) -> Recording:
    """Read every record that can be read; a cut-off file gives what precedes the cut."""
    recording = Recording()
    damaged = False
    with open(path, "rb") as stream:
        try:
            for record in StreamReader(stream, skip_magic=False).records:
                if isinstance(record, Schema):
                    recording.schemas[record.id] = record
                elif isinstance(record, Channel):
                    recording.channels[record.id] = record
                elif isinstance(record, Message):
                    recording.messages.append(record)
        except EndOfFile:
            # Cut off (a killed recorder, or one still writing): what precedes the cut is good.
            recording.truncated = True
            recording.error = "the file ends before its summary (cut off)"
        except Exception as error:  # the reader raises struct, CRC and MCAP errors on damage
            recording.truncated = damaged = True
            recording.error = f"{type(error).__name__}: {error}"
    if damaged and not recording.channels and not recording.messages:
        raise McapError(f"{path}: not a readable MCAP file ({recording.error})")
    return recording


def recover(source: Path, target: Path) -> Recording:
    """Rewrite what can be read of ``source`` (e.g. cut off mid-write) as a complete MCAP."""
    recording = read(source)
    with open(target, "wb") as stream:
        writer = Writer(stream, compression=CompressionType.ZSTD)
        writer.start(profile="", library=LIBRARY)
        schema_ids = {
            sid: writer.register_schema(name=s.name, encoding=s.encoding, data=s.data)
            for sid, s in recording.schemas.items()
        }
        channel_ids = {
            cid: writer.register_channel(
                topic=c.topic,
                message_encoding=c.message_encoding,
                schema_id=schema_ids.get(c.schema_id, 0),
                metadata=c.metadata,
            )
            for cid, c in recording.channels.items()
        }
        for message in recording.messages:
            writer.add_message(
                channel_id=channel_ids[message.channel_id],
                log_time=message.log_time,
                publish_time=message.publish_time,
                data=message.data,
                sequence=message.sequence,
            )
        writer.finish()
    return recording
