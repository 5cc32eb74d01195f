"""The `trustnav` command line: help everywhere, schema export, and pub/echo/keys on a live bus."""

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest
import typer
from testutil import wait_until
from typer.testing import CliRunner

from trustnav.cli import app
from trustnav_schemas import codec, keys
from trustnav_schemas.messages import MESSAGE_TYPES

PEER = Path(__file__).parents[1] / "bus" / "peer.py"
runner = CliRunner()


def _command_paths(command, prefix: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    paths = [prefix]
    # typer builds its groups on its own copy of click: a group is what has subcommands.
    if hasattr(command, "commands"):
        for name, sub in command.commands.items():
            paths += _command_paths(sub, (*prefix, name))
    return paths


@pytest.mark.parametrize(
    "path", _command_paths(typer.main.get_command(app)), ids=lambda p: " ".join(p) or "trustnav"
)
def test_every_command_has_help(path):
    result = runner.invoke(app, [*path, "--help"])
    assert result.exit_code == 0, result.output
    assert "Usage" in result.output


def test_cli_import_is_light():
    code = "import sys, trustnav.cli; print(sorted(m for m in ('torch', 'open3d', 'cv2', 'transformers') if m in sys.modules))"
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True
    )
    assert out.stdout.strip() == "[]"


def test_schemas_export(tmp_path):
    result = runner.invoke(app, ["schemas", "export", str(tmp_path)])
    assert result.exit_code == 0, result.output
    files = sorted(tmp_path.glob("*.schema.json"))
    assert len(files) == len(MESSAGE_TYPES)
    schema = json.loads((tmp_path / "trustnav.RgbdFrame.schema.json").read_text())
    assert schema["$id"] == "trustnav.RgbdFrame/v1"
    assert schema["properties"]["rgb"]["x-dtype"] == ["uint8"]
    assert "description" in schema["properties"]["T_world_camera"] or "$ref" in str(
        schema["properties"]["T_world_camera"]
    )


@pytest.mark.parametrize("stream", sorted(keys.TOPICS))
def test_pub_example_is_valid(stream):
    key = keys.TOPICS[stream].at("uav1")
    result = runner.invoke(app, ["pub", key.expr, "--example"])
    assert result.exit_code == 0, result.output
    codec.from_json(result.output, key.type)


def test_pub_refuses_invalid_message_naming_the_field():
    result = runner.invoke(
        app, ["pub", "trustnav/uav1/planner/goal", "--json", '{"goal_id": 1, "position": [1, 2]}']
    )
    assert result.exit_code == 2
    assert "position" in result.output


def test_pub_refuses_unknown_key():
    result = runner.invoke(app, ["pub", "trustnav/uav1/teleport", "--example"])
    assert result.exit_code == 2 and "unknown stream" in result.output


def _trustnav(*args: str, **kwargs) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "trustnav", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **kwargs,
    )


def test_pub_then_echo_over_the_bus(router_endpoint):
    echo = _trustnav(
        "echo",
        "trustnav/uav1/planner/goal",
        "--once",
        "--json",
        "--timeout",
        "30",
        "--connect",
        router_endpoint,
    )
    time.sleep(2.0)  # the echo session must be up before we publish
    pub = subprocess.run(
        [
            sys.executable,
            "-m",
            "trustnav",
            "pub",
            "trustnav/uav1/planner/goal",
            "--json",
            '{"goal_id": 7, "position": [1.5, -2.0, 1.2]}',
            "--rate",
            "5",
            "--count",
            "10",
            "--connect",
            router_endpoint,
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert pub.returncode == 0, pub.stderr
    out, err = echo.communicate(timeout=30)
    assert echo.returncode == 0, err
    line = json.loads(out.strip().splitlines()[0])
    assert line["key"] == "trustnav/uav1/planner/goal"
    assert line["message"]["goal_id"] == 7 and line["message"]["position"] == [1.5, -2.0, 1.2]


def test_echo_summarises_arrays(router_endpoint):
    echo = _trustnav(
        "echo",
        "trustnav/uav1/camera/rgbd",
        "--once",
        "--json",
        "--timeout",
        "30",
        "--connect",
        router_endpoint,
    )
    time.sleep(2.0)
    frame = codec.to_json(MESSAGE_TYPES["trustnav.RgbdFrame"].example())
    pub = subprocess.run(
        [
            sys.executable,
            "-m",
            "trustnav",
            "pub",
            "trustnav/uav1/camera/rgbd",
            "--json",
            frame,
            "--rate",
            "5",
            "--count",
            "10",
            "--connect",
            router_endpoint,
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert pub.returncode == 0, pub.stderr
    out, _ = echo.communicate(timeout=30)
    depth = json.loads(out.strip().splitlines()[0])["message"]["depth"]
    assert depth == {"shape": [6, 8], "dtype": "float32", "min": 2.5, "max": 2.5, "nan": 0}


def test_keys_lists_instances_and_traffic(router_endpoint):
    holder = subprocess.Popen(
        [sys.executable, str(PEER), "hold", router_endpoint], stdout=subprocess.PIPE, text=True
    )
    assert holder.stdout.readline().strip() == "ready"
    try:

        def listed() -> dict:
            result = subprocess.run(
                [
                    sys.executable,
                    "-m",
                    "trustnav",
                    "keys",
                    "--json",
                    "--duration",
                    "2.5",
                    "--connect",
                    router_endpoint,
                ],
                capture_output=True,
                text=True,
                timeout=60,
                check=True,
            )
            return json.loads(result.stdout)

        report: dict = {}

        def has_holder() -> bool:
            report.update(listed())
            return any(i["service"] == "peer" for i in report["instances"])

        assert wait_until(has_holder, timeout=30, interval=0.5)
        status_keys = [
            k for k in report["keys"] if k["key"] == "trustnav/uav1/status/peer/peer-hold"
        ]
        assert status_keys and status_keys[0]["type"] == "trustnav.ServiceStatus"
        assert 0.3 <= status_keys[0]["rate_hz"] <= 2.0
    finally:
        holder.terminate()
        holder.wait(timeout=10)


def test_verbose_works_under_the_root_command():
    # The root callback configures logging from --log-level first; a subcommand's --verbose
    # must still turn DEBUG on (a second basicConfig alone does nothing).
    code = (
        "import logging, sys\n"
        "from trustnav.cli import app\n"
        "try:\n"
        "    app(sys.argv[1:])\n"
        "except SystemExit:\n"
        "    pass\n"
        "print(logging.getLevelName(logging.getLogger().level))\n"
    )
    args = ["--log-level", "warning", "eval", "flights", "--list-ablations"]
    quiet = subprocess.run(
        [sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=120
    )
    loud = subprocess.run(
        [sys.executable, "-c", code, *args, "--verbose"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert quiet.stdout.strip().splitlines()[-1] == "WARNING", quiet.stderr
    assert loud.stdout.strip().splitlines()[-1] == "DEBUG", loud.stderr
