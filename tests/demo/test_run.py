"""The demo's checks before it flies."""

import shutil
from collections import namedtuple

import pytest

from trustnav.demo.run import DemoConfig, DemoError, check_free_space, run_demo

Usage = namedtuple("Usage", "total used free")


def test_a_nearly_full_disk_is_refused_before_the_flight(tmp_path, monkeypatch):
    monkeypatch.setattr(shutil, "disk_usage", lambda path: Usage(100e9, 99.5e9, 0.5e9))
    with pytest.raises(DemoError, match=r"only 0\.5 GB free under .*wants 2\.0 GB"):
        check_free_space(tmp_path, 2.0)
    check_free_space(tmp_path, 0.0)  # 0: no check
    # The whole demo stops there, before any service starts, and says why.
    with pytest.raises(DemoError, match="--min-free-gb 0"):
        run_demo(DemoConfig(out_dir=tmp_path / "run"), progress=lambda text: None)


def test_enough_space_passes(tmp_path, monkeypatch):
    monkeypatch.setattr(shutil, "disk_usage", lambda path: Usage(100e9, 10e9, 90e9))
    check_free_space(tmp_path, 2.0)
