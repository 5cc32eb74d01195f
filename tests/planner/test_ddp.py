"""`train planner` runs unchanged under torchrun: two gloo processes, one checkpoint."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from trustnav_planner.checkpoint import load_checkpoint


@pytest.mark.slow
def test_training_under_torchrun(tiny_dataset, tmp_path) -> None:
    config = tmp_path / "train.json"
    config.write_text(
        json.dumps(
            {
                "val_every": 4,
                "checkpoint_every": 4,
                "denoiser": {
                    "down_dims": [16, 32],
                    "n_groups": 4,
                    "time_embed_dim": 16,
                    "cond_embed_dim": 16,
                    "attention_heads": 2,
                },
            }
        )
    )
    out = tmp_path / "ckpt"
    torchrun = Path(sys.executable).with_name("torchrun")
    command = [
        str(torchrun), "--standalone", "--nproc_per_node", "2",
        "-m", "trustnav_planner.cli", "train", "--data", str(tiny_dataset), "--out", str(out),
        "--config", str(config), "--steps", "4", "--batch-size", "4", "--device", "cpu",
    ]  # fmt: skip
    result = subprocess.run(command, capture_output=True, text=True, timeout=240)
    assert result.returncode == 0, result.stderr[-3000:]
    card = json.loads((out / "model_card.json").read_text())
    assert card["world_size"] == 2 and card["steps"] == 4
    assert card["metrics"]["val_loss"] is not None
    load_checkpoint(out)
