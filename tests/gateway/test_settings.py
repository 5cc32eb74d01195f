"""Gateway settings from a TOML file, the environment and flags; bad values are named."""

import pytest

from trustnav_bus import SettingsError
from trustnav_gateway.service import GatewaySettings


def test_file_env_and_overrides(tmp_path, monkeypatch):
    config = tmp_path / "gateway.toml"
    config.write_text(
        'mavlink = "tcp:127.0.0.1:5760"\nsetpoint_rate_hz = 25\n'
        "[supervisor]\nstale_after_s = 0.4\ngeofence_min = [-3, -3, 0]\ngeofence_max = [3, 3, 2.5]\n"
        '[bus]\nnamespaces = ["uav7"]\n'
    )
    monkeypatch.setenv("TRUSTNAV_GATEWAY_SETPOINT_RATE_HZ", "30")
    settings = GatewaySettings.load(config, mavlink="udpin:0.0.0.0:14550")
    assert settings.mavlink == "udpin:0.0.0.0:14550"  # the flag wins
    assert settings.setpoint_rate_hz == 30  # the environment beats the file
    assert settings.supervisor.stale_after_s == 0.4
    assert settings.supervisor.geofence_max == (3.0, 3.0, 2.5)
    assert settings.bus.namespaces == ["uav7"]
    assert settings.link_config().stream_rates_hz["EXTENDED_SYS_STATE"] == 2.0


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ('mavlink = "http://vehicle"', "MAVLink connection 'http://vehicle' not understood"),
        ("[supervisor]\nmax_speed_mps = -1", "max_speed_mps must be a finite number > 0"),
        ("setpoint_rate_hz = 0", "setpoint_rate_hz"),
        ("[stream_rates_hz]\nNOT_A_MESSAGE = 5", "unknown MAVLink message 'NOT_A_MESSAGE'"),
    ],
)
def test_bad_values_are_named(tmp_path, text, expected):
    config = tmp_path / "gateway.toml"
    config.write_text(text)
    with pytest.raises((SettingsError, ValueError), match=expected):
        GatewaySettings.load(config)
