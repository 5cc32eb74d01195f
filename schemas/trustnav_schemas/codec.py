"""The one binary encoding of trustnav messages (msgpack, arrays as raw bytes) and its JSON twin.

Wire format: a msgpack map {"type": schema_name, "version": int, "data": {...fields}}, where each
numpy array is the map {"__nd__": [dtype, shape, raw little-endian bytes]}. Decoding validates the
type, the version and every field; any failure raises DecodeError with the reason.
"""

import json
from typing import Any, TypeVar

import msgpack
import numpy as np
from pydantic import ValidationError

from trustnav_schemas.arrays import ALLOWED_DTYPES
from trustnav_schemas.messages import MESSAGE_TYPES, Message

M = TypeVar("M", bound=Message)

ENCODING = "application/x-trustnav-msgpack"
_ARRAY_TAG = "__nd__"
#: Guards against hostile payloads that claim absurd sizes.
MAX_PAYLOAD_BYTES = 256 * 1024 * 1024


class DecodeError(ValueError):
    """A payload that is not a valid message of the expected type; the message says why."""


def _pack_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        array = np.ascontiguousarray(obj)
        if array.dtype.byteorder == ">":
            array = array.astype(array.dtype.newbyteorder("<"))
        return {_ARRAY_TAG: [array.dtype.str, list(array.shape), memoryview(array).cast("B")]}
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"cannot encode {type(obj).__name__}")


def _unpack_hook(obj: dict) -> Any:
    if len(obj) != 1 or _ARRAY_TAG not in obj:
        return obj
    try:
        dtype_str, shape, raw = obj[_ARRAY_TAG]
    except (TypeError, ValueError):
        raise DecodeError("malformed array: expected [dtype, shape, bytes]") from None
    if not isinstance(dtype_str, str) or dtype_str not in ALLOWED_DTYPES:
        raise DecodeError(f"array dtype {dtype_str!r} is not allowed")
    if not isinstance(shape, list) or not all(isinstance(d, int) and d >= 0 for d in shape):
        raise DecodeError(f"array shape {shape!r} is not a list of sizes")
    if not isinstance(raw, bytes):
        raise DecodeError("array data is not raw bytes")
    dtype = np.dtype(dtype_str)
    expected = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    if expected != len(raw):
        raise DecodeError(
            f"array of {dtype.name} {tuple(shape)} needs {expected} bytes, got {len(raw)}"
        )
    return np.frombuffer(raw, dtype=dtype).reshape(shape)


def encode(message: Message) -> bytes:
    """Message -> bytes (one copy of each array into the output buffer)."""
    envelope = {
        "type": message.schema_name,
        "version": message.schema_version,
        "data": message.model_dump(mode="python"),
    }
    return msgpack.packb(envelope, default=_pack_default, use_bin_type=True)


def decode_any(payload: bytes | bytearray | memoryview) -> Message:
    """bytes -> the message of whatever registered type the envelope names."""
    return _decode(payload, None)


def decode(payload: bytes | bytearray | memoryview, expected: type[M]) -> M:
    """bytes -> a message of type ``expected``; DecodeError says what was wrong."""
    return _decode(payload, expected)


def _decode(payload: bytes | bytearray | memoryview, expected: type[M] | None) -> M:
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise DecodeError(f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD_BYTES}")
    try:
        envelope = msgpack.unpackb(
            payload, object_hook=_unpack_hook, raw=False, strict_map_key=True
        )
    except DecodeError:
        raise
    except Exception as error:  # msgpack raises many types on garbage
        raise DecodeError(f"not msgpack: {type(error).__name__}: {error}") from None
    if not isinstance(envelope, dict) or set(envelope) != {"type", "version", "data"}:
        raise DecodeError("not a trustnav envelope {type, version, data}")
    name, version, data = envelope["type"], envelope["version"], envelope["data"]
    cls = MESSAGE_TYPES.get(name) if isinstance(name, str) else None
    if cls is None:
        raise DecodeError(f"unknown message type {name!r}")
    if expected is not None and cls is not expected:
        raise DecodeError(f"expected {expected.schema_name}, got {name}")
    if version != cls.schema_version:
        raise DecodeError(
            f"{name} version {version!r} is not the supported version {cls.schema_version}"
        )
    if not isinstance(data, dict):
        raise DecodeError(f"{name} data is not a map")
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
