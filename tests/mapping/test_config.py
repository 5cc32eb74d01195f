"""Mapping settings: defaults from the paper, bad values rejected by name, files and environment."""

import pytest
from pydantic import ValidationError

from trustnav_bus import SettingsError
from trustnav_mapping.config import MappingConfig
from trustnav_mapping.service import MappingSettings
from trustnav_schemas.concepts import TAU_HARD, TAU_SOFT


def test_defaults_follow_the_issue_and_the_paper():
    config = MappingConfig()
    assert config.local_shape == (80, 80, 30)
    assert (config.tau_hard, config.tau_soft) == (TAU_HARD, TAU_SOFT) == (0.3, 0.6)


@pytest.mark.parametrize(
    ("values", "field"),
    [
        ({"near_m": 6.0}, "near_m"),
        ({"tau_hard": 0.7}, "tau_hard"),
        ({"world_extent_m": (4.0, 16.0, 6.0)}, "world_extent_m"),
        ({"resolution_m": -0.1}, "resolution_m"),
        ({"decay_s": float("nan")}, "decay_s"),
        ({"voxel": 0.1}, "voxel"),
    ],
)
def test_bad_values_are_rejected_by_name(values, field):
    with pytest.raises(ValidationError, match=field):
        MappingConfig(**values)


def test_settings_from_a_toml_file_and_the_environment(tmp_path, monkeypatch):
    path = tmp_path / "mapping.toml"
    path.write_text(
        "reliability_wait_s = 0.1\n[mapping]\nresolution_m = 0.2\ndecay_s = inf\n"
        '[bus]\nnamespaces = ["uav7"]\n'
    )
    monkeypatch.setenv("TRUSTNAV_MAPPING_MAX_SPEED_MPS", "4.0")
    settings = MappingSettings.load(path)
    assert settings.mapping.local_shape == (40, 40, 15) and settings.mapping.decay_s == float("inf")
    assert settings.bus.namespaces == ["uav7"] and settings.max_speed_mps == 4.0
    path.write_text("[mapping]\ntau_soft = 0.1\n")
    with pytest.raises(SettingsError, match="tau_hard"):
        MappingSettings.load(path)
