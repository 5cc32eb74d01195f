"""Frame timestamps from each librealsense clock domain to epoch nanoseconds."""

import pytest

from trustnav_camera.clock import FrameClock

EPOCH_MS = 1_765_590_000_123.456  # an epoch time in ms, as global/system time domains give it


@pytest.mark.parametrize("domain", ["global_time", "system_time"])
def test_host_domains_are_epoch_milliseconds(domain) -> None:
    stamp = FrameClock().to_epoch_ns(EPOCH_MS, domain, arrival_ns=0)
    assert stamp == 1_765_590_000_123_456_000
    assert isinstance(stamp, int)


def test_hardware_clock_uses_the_fastest_transfer_seen() -> None:
    clock = FrameClock(window=8)
    offset_ns = 1_765_000_000_000_000_000  # host epoch time at device time 0
    device_ms = [1000.0, 1033.3, 1066.7, 1100.0]
    latency_ns = [9_000_000, 4_000_000, 7_000_000, 5_000_000]
    stamps = [
        clock.to_epoch_ns(t, "hardware_clock", round(t * 1e6) + offset_ns + lat)
        for t, lat in zip(device_ms, latency_ns, strict=True)
    ]
    best_so_far = [9_000_000, 4_000_000, 4_000_000, 4_000_000]
    for t, stamp, best in zip(device_ms, stamps, best_so_far, strict=True):
        assert stamp == round(t * 1e6) + offset_ns + best


def test_hardware_clock_window_forgets_old_offsets_and_restarts() -> None:
    clock = FrameClock(window=2)
    offset = 10**18
    clock.to_epoch_ns(5000.0, "hardware_clock", offset + 5_000_000_000 + 1_000)  # a fast one
    clock.to_epoch_ns(5010.0, "hardware_clock", offset + 5_010_000_000 + 5_000)
    stamp = clock.to_epoch_ns(5020.0, "hardware_clock", offset + 5_020_000_000 + 6_000)
    assert stamp == offset + 5_020_000_000 + 5_000  # the 1 us transfer fell out of the window
    # The device clock restarts (5 s back): the old offset must not be used.
    new_offset = offset + 9_000_000_000
    stamp = clock.to_epoch_ns(5.0, "hardware_clock", new_offset + 5_000_000 + 7_000)
    assert stamp == new_offset + 5_000_000 + 7_000


@pytest.mark.parametrize(
    ("timestamp", "domain", "message"),
    [
        (1.0, "device_clock", "unknown timestamp domain 'device_clock'"),
        (float("nan"), "global_time", "non-negative"),
        (-1.0, "global_time", "non-negative"),
    ],
)
def test_bad_timestamps_are_named(timestamp, domain, message) -> None:
    with pytest.raises(ValueError, match=message):
        FrameClock().to_epoch_ns(timestamp, domain, arrival_ns=0)


def test_window_must_hold_a_frame() -> None:
    with pytest.raises(ValueError, match="at least 1"):
        FrameClock(window=0)
