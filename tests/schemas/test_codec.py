"""The decoder turns every malformed payload into a DecodeError with a reason, never a crash."""

import msgpack
import numpy as np
import pytest

from trustnav_schemas import codec
from trustnav_schemas.messages import MESSAGE_TYPES, Goal, RgbdFrame, Trajectory


def test_random_garbage_always_gives_decode_error():
    rng = np.random.default_rng(1)
    for size in rng.integers(0, 4096, 3000):
        payload = rng.integers(0, 256, int(size), dtype=np.uint8).tobytes()
        with pytest.raises(codec.DecodeError):
            codec.decode(payload, RgbdFrame)


@pytest.mark.parametrize("name", sorted(MESSAGE_TYPES))
def test_every_truncation_gives_decode_error(name):
    cls = MESSAGE_TYPES[name]
    payload = codec.encode(cls.example())
    for cut in np.unique(np.linspace(0, len(payload) - 1, 60).astype(int)):
        with pytest.raises(codec.DecodeError):
            codec.decode(payload[:cut], cls)


def test_bit_flips_are_refused_or_decode_to_a_valid_message():
    rng = np.random.default_rng(2)
    payload = bytearray(codec.encode(Trajectory.example()))
    for _ in range(2000):
        corrupted = bytearray(payload)
        corrupted[rng.integers(len(corrupted))] ^= 1 << rng.integers(8)
        try:
            message = codec.decode(bytes(corrupted), Trajectory)
        except codec.DecodeError:
            continue
        assert np.isfinite(message.waypoints).all()


def test_wrong_type_on_a_key_is_named():
    with pytest.raises(
        codec.DecodeError, match=r"expected trustnav\.RgbdFrame, got trustnav\.Goal"
    ):
        codec.decode(codec.encode(Goal.example()), RgbdFrame)


def test_unsupported_version_is_named():
    envelope = msgpack.unpackb(codec.encode(Goal.example()))
    envelope["version"] = 99
    with pytest.raises(codec.DecodeError, match="version 99"):
        codec.decode(msgpack.packb(envelope), Goal)


def _frame_envelope():
    return msgpack.unpackb(codec.encode(RgbdFrame.example()), raw=False)


@pytest.mark.parametrize(
    ("mutate", "reason"),
    [
        (lambda nd: nd.__setitem__(0, "|O"), "not allowed"),
        (lambda nd: nd.__setitem__(1, [99, 99]), "needs"),
        (lambda nd: nd.__setitem__(1, [-1, 8]), "not a list of sizes"),
        (lambda nd: nd.__setitem__(2, "text"), "not raw bytes"),
        (lambda nd: nd.__setitem__(0, "<f4"), "float32 .6, 8, 3. needs 576 bytes"),
    ],
)
def test_bad_array_headers_are_named(mutate, reason):
    envelope = _frame_envelope()
    mutate(envelope["data"]["rgb"]["__nd__"])
    with pytest.raises(codec.DecodeError, match=reason):
        codec.decode(msgpack.packb(envelope, use_bin_type=True), RgbdFrame)


def test_decoded_arrays_are_zero_copy_views():
    frame = codec.decode(codec.encode(RgbdFrame.example()), RgbdFrame)
    assert not frame.rgb.flags.writeable
