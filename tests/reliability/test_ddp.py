"""`train reliability` runs unchanged under torchrun: two gloo processes, one checkpoint."""

import json
import subprocess
import sys
from pathlib import Path

import pytest


@pytest.mark.slow
def test_training_under_torchrun(tiny_dataset, tmp_path, tiny_config) -> None:
    student = tmp_path / "student.json"
    student.write_text(json.dumps(tiny_config.to_dict()))
    out = tmp_path / "ckpt"
    torchrun = Path(sys.executable).with_name("torchrun")
    command = [
        str(torchrun), "--standalone", "--nproc_per_node", "2",
        "-m", "trustnav_reliability.cli", "train",
        "--data", str(tiny_dataset), "--out", str(out), "--student-config", str(student),
        "--epochs", "2", "--batch-size", "2", "--num-workers", "0", "--device", "cpu",
    ]  # fmt: skip
    result = subprocess.run(command, capture_output=True, text=True, timeout=240)
    assert result.returncode == 0, result.stderr[-3000:]
    card = json.loads((out / "model_card.json").read_text())
    assert card["training"]["world_size"] == 2
    # 12 training samples split over 2 ranks, batches of 2: 3 steps per epoch.
    assert card["training"]["steps"] == 6
    # Validation ran on both ranks' shards and was summed: all 4 val samples at 64x96.
    assert card["metrics"]["val"]["n_pixels"] == 4 * 64 * 96
