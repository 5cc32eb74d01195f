"""`trustnav dataset generate` refuses the seeds reserved for closed-loop evaluation, before any
work, with one error line naming the range."""

import subprocess
import sys

import pytest

from trustnav_schemas.dataset import DatasetError
from trustnav_sim.dataset import DatasetConfig, generate_dataset, reserved_seed_error, scene_seed
from trustnav_sim.families import HELDOUT_SEEDS, VALIDATION_SEEDS

#: Scene 176439 of dataset seed 0 is generated from a validation seed.
DERIVED_INDEX = 176439


def test_reserved_seeds_are_refused_before_any_work(tmp_path):
    out = tmp_path / "refused"
    command = [sys.executable, "-m", "trustnav", "dataset", "generate", "--out", str(out)]
    result = subprocess.run(
        [*command, "--seed", "1000100005"], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 2, result.stderr
    errors = [line for line in result.stderr.splitlines() if line.startswith("error:")]
    assert errors == [
        "error: seed 1000100005 lies in the held-out evaluation range 1000100000..1000199999 "
        "(trustnav eval flights --suite heldout): datasets never train on it; choose another --seed"
    ]
    assert not out.exists()

    # A scene seed that an allowed dataset seed derives is fine: the warehouse generator
    # never rebuilds an evaluation family's layout from it.
    assert scene_seed(0, DERIVED_INDEX) in VALIDATION_SEEDS
    assert reserved_seed_error(DatasetConfig(seed=0, scenes=1, scene_start=DERIVED_INDEX)) is None


def test_the_check_behind_the_cli(tmp_path):
    with pytest.raises(DatasetError, match="held-out evaluation range"):
        generate_dataset(tmp_path / "a", DatasetConfig(seed=HELDOUT_SEEDS.stop - 1, scenes=1))
    assert not (tmp_path / "a").exists()
    assert reserved_seed_error(DatasetConfig(seed=VALIDATION_SEEDS.start - 1, scenes=20)) is None
