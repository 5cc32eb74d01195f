"""The binary encoding of trustnav messages (msgpack header + raw array tail) and its JSON twin.

Wire format (version 2, what `encode` writes), all integers little-endian::

    offset 0   b"TNV2"                          magic
    offset 4   uint32 H                         length of the header
    offset 8   H bytes of msgpack               {"type": schema_name, "version": int, "data": {...}}
    offset T   the tail                         T = 8 + H rounded up to a multiple of 64

In the header each numpy array is the map {"__nd__": [dtype, shape, offset, nbytes]}: ``dtype`` a
numpy dtype string (little-endian, one of ALLOWED_DTYPES), ``shape`` a list of sizes, and the array's
C-order bytes lie at ``T + offset`` in the payload, ``nbytes`` long. Arrays lie back to back in the
tail in the order they appear in the header, each starting at a multiple of 64 bytes (zero padding
between them, none after the last). Encoding copies each array exactly once, into the payload;
decoding copies nothing: arrays are read-only `np.frombuffer` views of the buffer passed to
`decode` (bytes, bytearray, memoryview or any contiguous buffer), which they keep alive.

Version 1 (no magic; the payload is one msgpack map, i.e. its first byte is 0x80-0x8f, 0xde or
0xdf) is still decoded, so recordings made before read back: there each array is
{"__nd__": [dtype, shape, raw bytes]} inside the map.

Decoding validates the framing (magic, header length, every array's dtype, shape, offset and size
against the payload), the type, the version and every field; any failure raises DecodeError with
the reason.
"""

import json
import math
from collections.abc import Callable
from typing import Any, TypeVar

import msgpack
import numpy as np
from pydantic import ValidationError

from trustnav_schemas.arrays import ALLOWED_DTYPES
from trustnav_schemas.messages import MESSAGE_TYPES, Message

M = TypeVar("M", bound=Message)

ENCODING = "application/x-trustnav-msgpack"
#: First bytes of a version-2 payload (header + raw tail).
MAGIC = b"TNV2"
#: Where each array starts in the tail, and where the tail starts in the payload.
ALIGNMENT = 64
_PREFIX = len(MAGIC) + 4  # magic + uint32 header length
_PAD = bytes(ALIGNMENT)
_ARRAY_TAG = "__nd__"
#: Guards against hostile payloads that claim absurd sizes.
MAX_PAYLOAD_BYTES = 256 * 1024 * 1024


class DecodeError(ValueError):
    """A payload that is not a valid message of the expected type; the message says why."""


def _align(size: int) -> int:
    return -(-size // ALIGNMENT) * ALIGNMENT


def _wire_array(array: np.ndarray) -> np.ndarray:
    """C-contiguous, little-endian (copies only an array that is neither)."""
    if array.dtype.byteorder == ">":
        array = array.astype(array.dtype.newbyteorder("<"))
    return np.ascontiguousarray(array)


def encode(message: Message) -> bytes:
    """Message -> bytes in the version-2 framing (each array copied once, into the payload)."""
    envelope = {
        "type": message.schema_name,
        "version": message.schema_version,
        "data": message.model_dump(mode="python"),
    }
    tail: list[memoryview] = []
    offsets: list[int] = []
    size = 0

    def default(obj: Any) -> Any:
        nonlocal size
        if isinstance(obj, np.ndarray):
            array = _wire_array(obj)
            offset = _align(size)
            size = offset + array.nbytes
            tail.append(memoryview(array).cast("B"))
            offsets.append(offset)
            return {_ARRAY_TAG: [array.dtype.str, list(array.shape), offset, array.nbytes]}
        if isinstance(obj, np.generic):
            return obj.item()
        raise TypeError(f"cannot encode {type(obj).__name__}")

    header = msgpack.packb(envelope, default=default, use_bin_type=True)
    parts: list[bytes | memoryview] = [MAGIC, len(header).to_bytes(4, "little"), header]
    if tail:
        position = _PREFIX + len(header)
        parts.append(_PAD[: _align(position) - position])
        end = 0
        for offset, raw in zip(offsets, tail, strict=True):
            parts.append(_PAD[: offset - end])
            parts.append(raw)
            end = offset + raw.nbytes
    return b"".join(parts)  # the one copy of every array


def decode_any(payload: bytes | bytearray | memoryview) -> Message:
    """A payload -> the message of whatever registered type the envelope names."""
    return _decode(payload, None)


def decode(payload: bytes | bytearray | memoryview, expected: type[M]) -> M:
    """A payload -> a message of type ``expected``; DecodeError says what was wrong.

    ``payload`` is any contiguous buffer; the message's arrays are read-only views of it."""
    return _decode(payload, expected)


def _as_bytes_view(payload: Any) -> memoryview:
    try:
        view = memoryview(payload)
    except TypeError:
        raise DecodeError(f"payload is a {type(payload).__name__}, not a byte buffer") from None
    if view.format != "B" or view.ndim != 1:
        if not view.c_contiguous:
            raise DecodeError("payload is not a contiguous buffer")
        view = view.cast("B")
    return view.toreadonly()


def _array_reader(view: memoryview, tail_start: int) -> Callable[[dict], Any]:
    """The msgpack object hook that turns version-2 array references into views of ``view``."""
    size = view.nbytes

    def hook(obj: dict) -> Any:
        if len(obj) != 1 or _ARRAY_TAG not in obj:
            return obj
        reference = obj[_ARRAY_TAG]
        if not isinstance(reference, list) or len(reference) != 4:
            raise DecodeError("malformed array: expected [dtype, shape, offset, nbytes]")
        dtype_str, shape, offset, nbytes = reference
        dtype = _check_dtype_shape(dtype_str, shape)
        if type(offset) is not int or offset < 0:
            raise DecodeError(f"array offset {offset!r} is not a non-negative integer")
        if type(nbytes) is not int or nbytes < 0:
            raise DecodeError(f"array nbytes {nbytes!r} is not a non-negative integer")
        count = math.prod(shape)
        if count * dtype.itemsize != nbytes:
            raise DecodeError(
                f"array of {dtype.name} {tuple(shape)} needs {count * dtype.itemsize} bytes, "
                f"header says {nbytes}"
            )
        if offset % dtype.itemsize:
            raise DecodeError(
                f"array offset {offset} is not aligned to its {dtype.itemsize}-byte items"
            )
        start = tail_start + offset
        if start + nbytes > size:
            raise DecodeError(
                f"array at tail offset {offset} of {nbytes} bytes ends at byte {start + nbytes}, "
                f"past the end of the {size}-byte payload"
            )
        return np.frombuffer(view, dtype=dtype, count=count, offset=start).reshape(shape)

    return hook


def _check_dtype_shape(dtype_str: Any, shape: Any) -> np.dtype:
    if not isinstance(dtype_str, str) or dtype_str not in ALLOWED_DTYPES:
        raise DecodeError(f"array dtype {dtype_str!r} is not allowed")
    if not isinstance(shape, list) or not all(type(d) is int and d >= 0 for d in shape):
        raise DecodeError(f"array shape {shape!r} is not a list of sizes")
    return np.dtype(dtype_str)


def _legacy_hook(obj: dict) -> Any:
    """Version 1: arrays inline as {"__nd__": [dtype, shape, raw bytes]}."""
    if len(obj) != 1 or _ARRAY_TAG not in obj:
        return obj
    try:
        dtype_str, shape, raw = obj[_ARRAY_TAG]
    except (TypeError, ValueError):
        raise DecodeError("malformed array: expected [dtype, shape, bytes]") from None
    dtype = _check_dtype_shape(dtype_str, shape)
    if not isinstance(raw, bytes):
        raise DecodeError("array data is not raw bytes")
    expected = math.prod(shape) * dtype.itemsize
    if expected != len(raw):
        raise DecodeError(
            f"array of {dtype.name} {tuple(shape)} needs {expected} bytes, got {len(raw)}"
        )
    return np.frombuffer(raw, dtype=dtype).reshape(shape)


def _unpack(data: Any, hook: Callable[[dict], Any]) -> Any:
    try:
        return msgpack.unpackb(data, object_hook=hook, raw=False, strict_map_key=True)
    except DecodeError:
        raise
    except Exception as error:  # msgpack raises many types on garbage
        raise DecodeError(f"not msgpack: {type(error).__name__}: {error}") from None


def _envelope(view: memoryview) -> Any:
    size = view.nbytes
    if size > MAX_PAYLOAD_BYTES:
        raise DecodeError(f"payload of {size} bytes exceeds {MAX_PAYLOAD_BYTES}")
    if view[: len(MAGIC)] == MAGIC:
        if size < _PREFIX:
            raise DecodeError(
                f"truncated: {size} bytes, the {MAGIC.decode()} prefix needs {_PREFIX}"
            )
        header_size = int.from_bytes(view[len(MAGIC) : _PREFIX], "little")
        if _PREFIX + header_size > size:
            raise DecodeError(
                f"header of {header_size} bytes overruns the {size}-byte payload (truncated?)"
            )
        hook = _array_reader(view, _align(_PREFIX + header_size))
        return _unpack(view[_PREFIX : _PREFIX + header_size], hook)
    if view[:3] == MAGIC[:3] and size >= len(MAGIC):
        raise DecodeError(f"unsupported wire format {bytes(view[: len(MAGIC)])!r}")
    return _unpack(view, _legacy_hook)


def _unchanged(data: dict) -> dict:
    return data


#: (schema_name, version) -> the translation of that version's data into version + 1's: how
#: recordings of an older schema stay readable. Only versions listed here are read.
UPGRADES: dict[tuple[str, int], Callable[[dict], dict]] = {
    # Version 2 added optional fields (the source frame's camera geometry), absent in version 1.
    ("trustnav.ReliabilityMap", 1): _unchanged,
}


def _decode(payload: Any, expected: type[M] | None) -> M:
    envelope = _envelope(_as_bytes_view(payload))
    if not isinstance(envelope, dict) or set(envelope) != {"type", "version", "data"}:
        raise DecodeError("not a trustnav envelope {type, version, data}")
    name, version, data = envelope["type"], envelope["version"], envelope["data"]
    cls = MESSAGE_TYPES.get(name) if isinstance(name, str) else None
    if cls is None:
        raise DecodeError(f"unknown message type {name!r}")
    if expected is not None and cls is not expected:
        raise DecodeError(f"expected {expected.schema_name}, got {name}")
    if not isinstance(data, dict):
        raise DecodeError(f"{name} data is not a map")
    while version != cls.schema_version:
        upgrade = UPGRADES.get((name, version)) if isinstance(version, int) else None
        if upgrade is None:
            raise DecodeError(
                f"{name} version {version!r} is not the supported version {cls.schema_version}"
            )
        data, version = upgrade(data), version + 1
    try:
        return cls.model_validate(data)
    except ValidationError as error:
        raise DecodeError(f"invalid {name}: {_summarise(error)}") from None


def _summarise(error: ValidationError, limit: int = 3) -> str:
    parts = []
    for item in error.errors()[:limit]:
        where = ".".join(str(p) for p in item["loc"]) or "message"
        parts.append(f"{where}: {item['msg']}")
    more = error.error_count() - limit
    return "; ".join(parts) + (f" (+{more} more)" if more > 0 else "")


def to_json(message: Message, *, indent: int | None = None) -> str:
    """Message -> JSON text, arrays as nested lists (NaN written as NaN)."""
    return message.model_dump_json(indent=indent)


def from_json(text: str | bytes, cls: type[M]) -> M:
    """JSON text -> a validated message of type ``cls``; DecodeError says what was wrong."""
    try:
        data = json.loads(text)
    except json.JSONDecodeError as error:
        raise DecodeError(f"not JSON: {error}") from None
    if not isinstance(data, dict):
        raise DecodeError(f"{cls.schema_name} JSON must be an object")
    try:
        return cls.model_validate(data)
    except ValidationError as error:
        raise DecodeError(f"invalid {cls.schema_name}: {_summarise(error)}") from None


def json_schema(cls: type[Message]) -> dict:
    """JSON Schema of a message type, with its name, version and wire encoding."""
    schema = cls.model_json_schema()
    schema["$id"] = f"{cls.schema_name}/v{cls.schema_version}"
    schema["title"] = cls.schema_name
    schema["x-trustnav-version"] = cls.schema_version
    schema["x-trustnav-encoding"] = ENCODING
    return schema
