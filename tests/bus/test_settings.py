"""Settings precedence (flags > environment > file > defaults) and clear errors."""

import json

import pytest
from pydantic_settings import SettingsConfigDict

from trustnav_bus import BusSettings, ServiceSettings, SettingsError


class DemoSettings(ServiceSettings):
    model_config = SettingsConfigDict(
        env_prefix="TRUSTNAV_DEMO_", extra="forbid", env_nested_delimiter="__"
    )
    rate_hz: float = 5.0


def test_defaults_connect_to_local_router_without_multicast():
    settings = BusSettings()
    assert settings.connect == ["tcp/127.0.0.1:7447"] and not settings.multicast_scouting
    config = settings.zenoh()
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False
    assert json.loads(config.get_json("mode")) == "peer"


def test_precedence(tmp_path, monkeypatch):
    path = tmp_path / "demo.json"
    path.write_text(json.dumps({"rate_hz": 7, "bus": {"namespaces": ["uav2"]}}))
    assert DemoSettings.load(path).rate_hz == 7
    monkeypatch.setenv("TRUSTNAV_DEMO_RATE_HZ", "9")
    assert DemoSettings.load(path).rate_hz == 9
    assert DemoSettings.load(path, rate_hz=11).rate_hz == 11
    loaded = DemoSettings.load(path, bus={"mode": "client"})
    assert loaded.bus.mode == "client" and loaded.bus.namespaces == ["uav2"]


def test_toml_file(tmp_path):
    path = tmp_path / "demo.toml"
    path.write_text('rate_hz = 3.0\n[bus]\nnamespaces = ["uav1", "uav2"]\n')
    loaded = DemoSettings.load(path)
    assert loaded.rate_hz == 3.0 and loaded.bus.namespaces == ["uav1", "uav2"]


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("{not json", "not valid JSON"),
        ('{"rate_hz": "fast"}', "rate_hz"),
        ('{"speed": 1}', "speed"),
        ('{"bus": {"namespaces": ["a/b"]}}', "namespace"),
        ("[1, 2]", "top level"),
    ],
)
def test_bad_files_name_the_problem(tmp_path, content, message):
    path = tmp_path / "bad.json"
    path.write_text(content)
    with pytest.raises(SettingsError, match=message):
        DemoSettings.load(path)


def test_missing_file(tmp_path):
    with pytest.raises(SettingsError, match="does not exist"):
        DemoSettings.load(tmp_path / "absent.json")


def test_environment_lists_as_json(monkeypatch):
    monkeypatch.setenv("TRUSTNAV_BUS_NAMESPACES", '["uav1", "uav2"]')
    assert BusSettings().namespaces == ["uav1", "uav2"]
