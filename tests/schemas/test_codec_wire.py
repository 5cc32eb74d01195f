"""The version-2 framing (msgpack header + raw tail): layout, zero copy, hostile offsets, old format."""

import time

import msgpack
import numpy as np
import pytest

from trustnav.recording.mcapfile import McapRecorder, read
from trustnav_schemas import codec, keys
from trustnav_schemas.messages import MESSAGE_TYPES, Goal, ReliabilityMap, RgbdFrame, Trajectory


def _align(size: int) -> int:
    return -(-size // 64) * 64


def _split(payload: bytes) -> tuple[dict, bytes]:
    """A version-2 payload -> (its msgpack header, its tail), read without the codec."""
    assert payload[:4] == b"TNV2"
    size = int.from_bytes(payload[4:8], "little")
    return msgpack.unpackb(payload[8 : 8 + size], raw=False), payload[_align(8 + size) :]


def _join(header: dict, tail: bytes) -> bytes:
    packed = msgpack.packb(header, use_bin_type=True)
    pad = _align(8 + len(packed)) - 8 - len(packed)
    return b"TNV2" + len(packed).to_bytes(4, "little") + packed + bytes(pad) + tail


def legacy_encode(message) -> bytes:
    """The version-1 encoder as it was: one msgpack map, arrays inline as raw bytes."""

    def default(obj):
        if isinstance(obj, np.ndarray):
            array = np.ascontiguousarray(obj)
            return {"__nd__": [array.dtype.str, list(array.shape), array.tobytes()]}
        if isinstance(obj, np.generic):
            return obj.item()
        raise TypeError(type(obj).__name__)

    envelope = {
        "type": message.schema_name,
        "version": message.schema_version,
        "data": message.model_dump(mode="python"),
    }
    return msgpack.packb(envelope, default=default, use_bin_type=True)


def _equal(a, b) -> bool:
    if isinstance(a, np.ndarray):
        return a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b, equal_nan=True)
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_equal(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple):
        return len(a) == len(b) and all(_equal(x, y) for x, y in zip(a, b, strict=True))
    return a == b


def test_layout_is_magic_header_then_aligned_arrays():
    frame = RgbdFrame.example(width=64, height=48)
    payload = codec.encode(frame)
    assert isinstance(payload, bytes)
    header, tail = _split(payload)
    assert header["type"] == "trustnav.RgbdFrame"
    end = 0
    for name in ("rgb", "depth"):
        dtype, shape, offset, nbytes = header["data"][name]["__nd__"]
        array = getattr(frame, name)
        assert (dtype, tuple(shape), nbytes) == (array.dtype.str, array.shape, array.nbytes)
        assert offset % 64 == 0 and offset >= end
        assert tail[offset : offset + nbytes] == array.tobytes()
        end = offset + nbytes
    assert len(tail) == end  # nothing after the last array


@pytest.mark.parametrize("name", sorted(MESSAGE_TYPES))
@pytest.mark.parametrize("wrap", [bytes, bytearray, memoryview, lambda b: np.frombuffer(b, "u1")])
def test_every_type_round_trips_from_any_buffer(name, wrap):
    message = MESSAGE_TYPES[name].example()
    decoded = codec.decode(wrap(codec.encode(message)), type(message))
    assert _equal(decoded.model_dump(), message.model_dump())


@pytest.mark.parametrize("name", sorted(MESSAGE_TYPES))
def test_old_format_payloads_still_decode(name):
    message = MESSAGE_TYPES[name].example()
    payload = legacy_encode(message)
    assert payload[0] in (0xDE, 0xDF) or 0x80 <= payload[0] <= 0x8F  # a msgpack map, no magic
    assert _equal(codec.decode(payload, type(message)).model_dump(), message.model_dump())
    assert _equal(codec.decode_any(payload).model_dump(), message.model_dump())


def test_arrays_of_a_writable_buffer_are_zero_copy_and_stay_read_only():
    buffer = bytearray(codec.encode(RgbdFrame.example()))
    frame = codec.decode(buffer, RgbdFrame)
    raw = np.frombuffer(buffer, dtype=np.uint8)
    assert np.shares_memory(frame.rgb, raw) and np.shares_memory(frame.depth, raw)
    for array in (frame.rgb, frame.depth):
        assert not array.flags.writeable
        with pytest.raises(ValueError):
            array[0, 0] = 0
        with pytest.raises(ValueError):
            array.flags.writeable = True


def test_non_contiguous_arrays_encode_their_values():
    frame = RgbdFrame.example(width=16, height=12)
    flipped = frame.model_copy(update={"rgb": frame.rgb[:, ::-1]})
    assert not flipped.rgb.flags.c_contiguous
    back = codec.decode(codec.encode(flipped), RgbdFrame)
    assert np.array_equal(back.rgb, frame.rgb[:, ::-1])


def test_unsupported_version_is_named():
    header, tail = _split(codec.encode(Goal.example()))
    header["version"] = 99
    with pytest.raises(codec.DecodeError, match="version 99"):
        codec.decode(_join(header, tail), Goal)


def test_a_version_1_reliability_map_is_read_as_version_2_without_camera_geometry():
    header, tail = _split(codec.encode(ReliabilityMap.example()))
    assert header["version"] == 2
    for name in ("intrinsics", "T_world_camera"):
        del header["data"][name]
    header["version"] = 1
    back = codec.decode(_join(header, tail), ReliabilityMap)
    assert back.intrinsics is None and back.T_world_camera is None
    assert np.array_equal(back.reliability, ReliabilityMap.example().reliability)
    header["version"] = 0  # no translation from a version that never existed
    with pytest.raises(codec.DecodeError, match="version 0"):
        codec.decode(_join(header, tail), ReliabilityMap)


def _frame_parts():
    return _split(codec.encode(RgbdFrame.example()))


@pytest.mark.parametrize(
    ("mutate", "reason"),
    [
        (lambda nd: nd.__setitem__(0, "|O"), "dtype '|O' is not allowed"),
        (lambda nd: nd.__setitem__(0, ">f4"), "dtype '>f4' is not allowed"),
        (lambda nd: nd.__setitem__(1, [-1, 8]), "not a list of sizes"),
        (lambda nd: nd.__setitem__(1, [True, 8, 3]), "not a list of sizes"),
        (lambda nd: nd.__setitem__(1, [6, 8, 4]), r"\(6, 8, 4\) needs 768 bytes, header says 192"),
        (lambda nd: nd.__setitem__(1, [2**40, 2**40, 3]), "needs"),
        (lambda nd: nd.__setitem__(2, -64), "offset -64 is not a non-negative integer"),
        (lambda nd: nd.__setitem__(2, "0"), "offset '0' is not a non-negative integer"),
        (lambda nd: nd.__setitem__(2, 1 << 40), "past the end"),
        (lambda nd: nd.__setitem__(2, 256), "past the end"),
        (lambda nd: nd.__setitem__(3, -1), "nbytes -1 is not"),
        (lambda nd: nd.__setitem__(3, 10**12), "header says"),
        (lambda nd: nd.append(0), r"expected \[dtype, shape, offset, nbytes\]"),
        (lambda nd: nd.pop(), r"expected \[dtype, shape, offset, nbytes\]"),
    ],
)
def test_bad_array_references_are_named(mutate, reason):
    header, tail = _frame_parts()
    mutate(header["data"]["depth"]["__nd__"])
    with pytest.raises(codec.DecodeError, match=reason):
        codec.decode(_join(header, tail), RgbdFrame)


def test_misaligned_offset_is_named():
    header, tail = _frame_parts()
    header["data"]["depth"]["__nd__"][2] += 2  # float32 items at 4-byte boundaries
    with pytest.raises(codec.DecodeError, match="not aligned to its 4-byte items"):
        codec.decode(_join(header, tail), RgbdFrame)


def test_array_reference_that_is_not_a_list_is_named():
    header, tail = _frame_parts()
    header["data"]["rgb"]["__nd__"] = "x"
    with pytest.raises(codec.DecodeError, match="malformed array"):
        codec.decode(_join(header, tail), RgbdFrame)


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (b"TNV2", "truncated: 4 bytes"),
        (b"TNV2\x01\x00", "truncated: 6 bytes"),
        (b"TNV2\xff\xff\xff\x00" + bytes(64), "header of 16777215 bytes overruns"),
        (b"TNV9" + bytes(64), r"unsupported wire format b'TNV9'"),
        (b"TNV2\x04\x00\x00\x00\xc1\xc1\xc1\xc1", "not msgpack"),
        (b"TNV2\x01\x00\x00\x00\x07", "not a trustnav envelope"),
    ],
)
def test_bad_framing_is_named(payload, reason):
    with pytest.raises(codec.DecodeError, match=reason):
        codec.decode(payload, RgbdFrame)


@pytest.mark.parametrize("payload", ["TNV2", 12, None, np.zeros((4, 4), np.float32)[:, ::2]])
def test_what_is_not_a_byte_buffer_is_named(payload):
    with pytest.raises(codec.DecodeError, match=r"not a byte buffer|not a contiguous buffer"):
        codec.decode(payload, RgbdFrame)


def test_oversized_payload_is_refused(monkeypatch):
    monkeypatch.setattr(codec, "MAX_PAYLOAD_BYTES", 100)
    with pytest.raises(codec.DecodeError, match="exceeds 100"):
        codec.decode(codec.encode(RgbdFrame.example()), RgbdFrame)


def test_recording_round_trips_both_formats(tmp_path):
    path = tmp_path / "flight.mcap"
    key = keys.CAMERA_RGBD.at("uav1").expr
    small_key = keys.PLANNER_TRAJECTORY.at("uav1").expr
    frame, trajectory = RgbdFrame.example(width=32, height=24), Trajectory.example()
    payloads = [
        (key, codec.encode(frame)),
        (key, legacy_encode(frame)),
        (small_key, codec.encode(trajectory)),
    ]
    recorder = McapRecorder(path, foxglove=False)
    for topic, payload in payloads:
        assert recorder.write(topic, payload, time.time_ns())
    recorder.close()
    rows = read(path).native_messages()
    assert [(topic, m.data) for topic, m in rows] == payloads  # byte for byte
    for (_, message), original in zip(rows, (frame, frame, trajectory), strict=True):
        decoded = codec.decode(message.data, type(original))
        assert _equal(decoded.model_dump(), original.model_dump())
