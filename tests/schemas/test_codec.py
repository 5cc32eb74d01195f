"""The decoder turns every malformed payload into a DecodeError with a reason, never a crash.

The version-2 framing itself (offsets, the old format, recordings) is tested in test_codec_wire.py.
"""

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


def test_decoded_arrays_are_zero_copy_views():
    payload = codec.encode(RgbdFrame.example())
    frame = codec.decode(payload, RgbdFrame)
    raw = np.frombuffer(payload, dtype=np.uint8)
    assert np.shares_memory(frame.rgb, raw) and np.shares_memory(frame.depth, raw)
    assert not frame.rgb.flags.writeable and not frame.depth.flags.writeable
