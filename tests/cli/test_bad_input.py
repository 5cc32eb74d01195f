"""Bad input ends in one `error: …` line and a non-zero exit, never in a traceback.

Every command that reads a file or a directory (and the few that parse an address) is run as a
subprocess, `python -m trustnav …`, on a missing and on a malformed input: garbage bytes, invalid
JSON or TOML, the wrong schema, a file where a folder belongs. Each distinct error path is run
once. Most of the time is interpreter and torch start-up, so the selected cases run a few at a
time (one module fixture) and each test checks its case's outcome.
"""

import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

#: subprocesses at once: even on a busy two-core machine, four finish their imports sooner
PARALLEL = 4
TIMEOUT_S = 180

# id -> (arguments, a text the error line must contain). In the arguments, {d} is the folder of
# bad inputs (see `bad`); "missing…" names nothing there.
CASES: dict[str, tuple[tuple[str, ...], str]] = {
    # the root CLI
    "demo --scene missing": (("demo", "--scene", "{d}/missing.json"), "missing.json"),
    "demo --scene garbage bytes": (("demo", "--scene", "{d}/garbage.json"), "garbage.json"),
    "up --config wrong schema": (("up", "--config", "{d}/wrong.toml"), "bogus_field"),
    "up --log-dir under a file": (
        ("up", "--service", "recorder", "--no-router", "--log-dir", "{d}/garbage.bin/logs"),
        "--log-dir",
    ),
    "router --config invalid JSON5": (("router", "--config", "{d}/invalid.json"), "invalid.json"),
    "router --listen bad endpoint": (("router", "--listen", "bogus"), "bogus"),
    "schemas export under a file": (("schemas", "export", "{d}/garbage.bin/out"), "garbage.bin"),
    "pub --json invalid JSON": (
        ("pub", "trustnav/uav1/planner/goal", "--json", "{not json"),
        "--json is not JSON",
    ),
    "pub --connect bad endpoint": (
        (
            "pub",
            "trustnav/uav1/planner/goal",
            "--json",
            '{"goal_id": 1, "position": [1, 2, 1]}',
            "-c",
            "x",
        ),
        "endpoint",
    ),
    # recordings
    "record info missing": (("record", "info", "{d}/missing.mcap"), "missing.mcap"),
    "record recover not MCAP": (("record", "recover", "{d}/garbage.bin"), "not a readable MCAP"),
    "record -o in a missing folder": (
        ("record", "-o", "{d}/missing/flight.mcap", "--duration", "1"),
        "does not exist",
    ),
    "replay not MCAP": (("replay", "{d}/garbage.bin"), "not a readable MCAP"),
    # services: the settings file (shared by all), then each service's own inputs
    "service mapping --config garbage bytes": (
        ("service", "mapping", "--config", "{d}/garbage.json"),
        "garbage.json",
    ),
    "service vehicle_gateway --config invalid TOML": (
        ("service", "vehicle_gateway", "--config", "{d}/bad.toml"),
        "not valid TOML",
    ),
    "service sim_vehicle --config wrong schema": (
        ("service", "sim_vehicle", "--config", "{d}/wrong.toml"),
        "bogus_field",
    ),
    "service realsense_camera --config wrong schema": (
        ("service", "realsense_camera", "--config", "{d}/wrong.toml"),
        "bogus_field",
    ),
    "service sim_camera --scene invalid JSON": (
        ("service", "sim_camera", "--scene", "{d}/invalid.json"),
        "invalid.json",
    ),
    "service recorder -o under a file": (
        ("service", "recorder", "-o", "{d}/garbage.bin/flight.mcap"),
        "garbage.bin",
    ),
    "service planner --checkpoint malformed": (
        ("service", "planner", "--checkpoint", "{d}/ckpt"),
        "model_card.json",
    ),
    "service reliability --checkpoint malformed": (
        ("service", "reliability", "--checkpoint", "{d}/ckpt"),
        "model_card.json",
    ),
    # datasets
    "dataset generate --scene-files invalid JSON": (
        ("dataset", "generate", "--out", "{d}/new", "--scenes", "1", "--scene-files", "{d}/scenes"),
        "bad.json",
    ),
    "dataset generate --out a file": (
        ("dataset", "generate", "--out", "{d}/garbage.bin", "--scenes", "1"),
        "garbage.bin",
    ),
    "dataset info wrong schema": (("dataset", "info", "{d}/dataset_wrong"), "missing field"),
    "dataset preview malformed manifest": (
        ("dataset", "preview", "{d}/dataset", "--out", "{d}/sheet.png"),
        "manifest.json",
    ),
    "dataset merge missing": (
        ("dataset", "merge", "--out", "{d}/merged", "{d}/missing", "{d}/dataset"),
        "missing",
    ),
    # the simulator
    "sim check --scene-files invalid JSON": (
        ("sim", "check", "--scenes", "0", "--scene-files", "{d}/scenes"),
        "bad.json",
    ),
    "sim render --scene garbage bytes": (
        ("sim", "render", "--scene", "{d}/garbage.json", "--camera", "1,1,1,0", "--out", "{d}/r"),
        "garbage.json",
    ),
    "sim scene --out under a file": (
        ("sim", "scene", "--seed", "1", "--out", "{d}/garbage.bin/scene.json"),
        "garbage.bin",
    ),
    "sim scene out-of-range knob": (
        ("sim", "scene", "--seed", "1", "--out", "{d}/scene.json", "--clutter", "5"),
        "clutter",
    ),
    "sim vehicle --start malformed": (("sim", "vehicle", "--start", "1,2"), "--start"),
    # the vehicle through a gateway
    "vehicle arm --connect bad endpoint": (
        ("vehicle", "arm", "--connect", "not-an-endpoint"),
        "not-an-endpoint",
    ),
    "vehicle pattern unknown kind": (("vehicle", "pattern", "zigzag"), "zigzag"),
    # evaluation and training (torch start-up: one case per command; `eval flights` has its own
    # in tests/eval/test_flights.py)
    "eval mapping --data malformed manifest": (
        ("eval", "mapping", "--data", "{d}/dataset"),
        "manifest.json",
    ),
    "eval planner --data missing": (("eval", "planner", "--data", "{d}/missing"), "missing"),
    "eval reliability --data malformed manifest": (
        ("eval", "reliability", "--data", "{d}/dataset"),
        "manifest.json",
    ),
    "train planner --config not an object": (
        (
            "train",
            "planner",
            "--data",
            "{d}/dataset",
            "--out",
            "{d}/tp",
            "--config",
            "{d}/list.json",
        ),
        "list.json",
    ),
    "train reliability --student-config invalid JSON": (
        (
            "train",
            "reliability",
            "--data",
            "{d}/dataset",
            "--out",
            "{d}/tr",
            "--student-config",
            "{d}/invalid.json",
        ),
        "invalid.json",
    ),
    "reliability features --data missing": (
        ("reliability", "features", "--data", "{d}/missing"),
        "missing",
    ),
    "bench planner --checkpoint malformed": (
        ("bench", "planner", "--checkpoint", "{d}/ckpt"),
        "model_card.json",
    ),
    "bench reliability --ckpt missing": (
        ("bench", "reliability", "--ckpt", "{d}/missing"),
        "missing",
    ),
}


@pytest.fixture(scope="module")
def bad(tmp_path_factory) -> Path:
    """A folder of bad inputs; the commands also run in it, so nothing they write lands elsewhere."""
    d = tmp_path_factory.mktemp("bad-input")
    garbage = b"\x00\xff\xfe garbage \x01\x02"
    (d / "garbage.bin").write_bytes(garbage)
    (d / "garbage.json").write_bytes(garbage)
    (d / "invalid.json").write_text("{not json")
    (d / "wrong.json").write_text('{"foo": 1}')
    (d / "list.json").write_text("[1, 2]")
    (d / "bad.toml").write_text("this is = not [toml")
    (d / "wrong.toml").write_text("bogus_field = 3\n")
    (d / "scenes").mkdir()
    (d / "scenes" / "bad.json").write_text("{not json")
    (d / "dataset").mkdir()
    (d / "dataset" / "manifest.json").write_text("{not json")
    (d / "dataset_wrong").mkdir()
    (d / "dataset_wrong" / "manifest.json").write_text('{"foo": 1}')
    (d / "ckpt").mkdir()
    (d / "ckpt" / "model_card.json").write_text("{not json")
    (d / "ckpt" / "model.safetensors").write_bytes(garbage)
    return d


def _run(case: str, d: Path) -> subprocess.CompletedProcess:
    argv = [sys.executable, "-m", "trustnav", *(a.replace("{d}", str(d)) for a in CASES[case][0])]
    env = {**os.environ, "NO_COLOR": "1", "COLUMNS": "200"}
    try:
        return subprocess.run(
            argv,
            cwd=d,
            env=env,
            stdin=subprocess.DEVNULL,
            capture_output=True,
            text=True,
            timeout=TIMEOUT_S,
        )
    except subprocess.TimeoutExpired as error:  # one case's failure, not the whole module's
        stderr = error.stderr or b""
        stderr = stderr if isinstance(stderr, str) else stderr.decode(errors="replace")
        return subprocess.CompletedProcess(
            argv, -1, "", f"{stderr}\n(timed out after {TIMEOUT_S} s)"
        )


@pytest.fixture(scope="module")
def outcomes(request, bad) -> dict[str, subprocess.CompletedProcess]:
    """The selected cases of this module, run a few at a time, once."""
    wanted = []
    for item in request.session.items:
        callspec = getattr(item, "callspec", None)
        if item.module is request.module and callspec is not None and "case" in callspec.params:
            wanted.append(callspec.params["case"])
    wanted.reverse()  # the slow, torch-importing cases are listed last: start them first
    with ThreadPoolExecutor(PARALLEL) as pool:
        return dict(zip(wanted, pool.map(lambda case: _run(case, bad), wanted), strict=True))


@pytest.mark.parametrize("case", list(CASES))
def test_bad_input_ends_in_one_error_line(case, outcomes):
    result = outcomes[case]
    report = f"exit {result.returncode}\nstderr:\n{result.stderr[-3000:]}"
    assert "Traceback" not in result.stderr, report
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert lines and lines[-1].startswith("error: "), report
    assert CASES[case][1] in lines[-1], report
    assert sum(line.startswith("error: ") for line in lines) == 1, report
    assert result.returncode == 2, report


def test_typer_keeps_its_usage_error_for_a_wrong_flag(bad):
    """A flag typer itself cannot parse still gets typer's usage box (exit 2), not a traceback."""
    result = subprocess.run(
        [sys.executable, "-m", "trustnav", "demo", "--seed", "not-a-number"],
        cwd=bad,
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
    )
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert "Usage:" in result.stderr and "--seed" in result.stderr
