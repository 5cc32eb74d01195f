"""When the recorder stops writing."""

from pathlib import Path

from trustnav.recording.limits import SpaceLimits


def test_space_limits_name_the_full_disk_or_the_cap():
    limits = SpaceLimits(min_free_mb=500.0, max_size_mb=100.0)
    folder = Path("/runs")
    assert limits.problem(free_bytes=600_000_000, size_bytes=99_000_000, folder=folder) is None
    full = limits.problem(free_bytes=400_000_000, size_bytes=1_000, folder=folder)
    assert full == "400 MB free on the disk under /runs (at least 500 MB must stay free)"
    capped = limits.problem(free_bytes=10**12, size_bytes=100_000_000, folder=folder)
    assert capped == "the recording reached 100.0 MB (cap 100 MB)"
    assert SpaceLimits(max_size_mb=0.0).problem(10**12, 10**12, folder) is None  # 0: no cap
