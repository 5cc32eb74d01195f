"""`trustnav eval flights`: the same command gives the same flights, whatever the workers; bad
input ends in one error line; a killed worker or a killed run loses no finished flight."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from trustnav.recording.mcapfile import read
from trustnav_eval.flights.metrics import OUTCOME_FIELDS
from trustnav_sim.scene import Box, Light, Scene, save_scene

TRUSTNAV = [sys.executable, "-m", "trustnav"]


def short_scene(name: str, pane_y: float) -> Scene:
    """A small room: a 7 m flight past a glass pane and a crate."""
    return Scene(
        name=name,
        bounds=((0.0, 0.0, 0.0), (11.0, 6.0, 3.2)),
        boxes=[
            Box(center=(5.0, pane_y, 1.2), size=(0.03, 1.6, 2.4), material="glass"),
            Box(center=(5.0, pane_y, 2.45), size=(0.08, 1.6, 0.1), material="diffuse"),
            Box(center=(7.5, 1.0, 0.5), size=(1.0, 1.0, 1.0), material="diffuse"),
            Box(center=(10.97, 3.0, 1.4), size=(0.05, 2.0, 1.2), material="emitter"),
        ],
        lights=[Light(position=(x, 3.0, 2.9), intensity=5.0) for x in (2.5, 5.5, 8.5)],
        start=(1.5, 3.0, 1.5),
        goal=(8.5, 3.2, 1.5),
    )


@pytest.fixture(scope="module")
def scenes(tmp_path_factory) -> Path:
    directory = tmp_path_factory.mktemp("scenes")
    save_scene(short_scene("pane_north", 4.2), directory / "a.json")
    save_scene(short_scene("pane_south", 1.9), directory / "b.json")
    return directory


def eval_flights(*args: str, timeout: float = 400) -> subprocess.CompletedProcess:
    return subprocess.run(
        [*TRUSTNAV, "eval", "flights", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def rows(out: Path) -> dict[tuple, dict]:
    lines = (out / "flights.jsonl").read_text().splitlines()
    return {(r["flight_id"], r["method"], r["ablation"]): r for r in map(json.loads, lines)}


@pytest.mark.slow
def test_same_command_same_flights_whatever_the_workers(scenes, tmp_path):
    """Two short flights flown twice, by one worker and by two: identical outcomes and times."""
    common = ["--scene-files", str(scenes), "--flights", "2", "--timeout", "25", "--json"]
    one = eval_flights(*common, "--workers", "1", "--out", str(tmp_path / "one"))
    assert one.returncode == 0, one.stderr
    two = eval_flights(*common, "--workers", "2", "--out", str(tmp_path / "two"))
    assert two.returncode == 0, two.stderr
    a, b = rows(tmp_path / "one"), rows(tmp_path / "two")
    assert sorted(a) == sorted(b) and len(a) == 2
    for key in a:
        assert not a[key]["error"], a[key]["error"]
        assert {f: a[key][f] for f in OUTCOME_FIELDS} == {f: b[key][f] for f in OUTCOME_FIELDS}
        assert a[key]["plans"] > 10 and a[key]["sim_s"] > 3
    summary = json.loads(one.stdout)
    for field in ("n_flights", "success_rate", "success_ci95", "contact_rate", "contact_ci95"):
        assert field in summary
    assert {"per_family", "per_method", "ablations"} <= set(summary)
    assert summary["n_flights"] == 2
    for name in ("flights.csv", "flights.json", "report.md"):
        assert (tmp_path / "one" / name).is_file()

    # --report writes the same outputs again from flights.jsonl, flying nothing.
    written = (tmp_path / "one" / "flights.json").read_text()
    (tmp_path / "one" / "flights.json").unlink()
    again = eval_flights("--out", str(tmp_path / "one"), "--report", "--json")
    assert again.returncode == 0, again.stderr
    assert json.loads(again.stdout)["ablations"] == json.loads(written)["ablations"]
    assert json.loads((tmp_path / "one" / "flights.json").read_text()) == json.loads(written)
    # A row of a method the run no longer holds (an earlier --resume with more methods) is
    # kept in flights.jsonl but left out of the run's report.
    flights_file = tmp_path / "one" / "flights.jsonl"
    foreign = json.loads(flights_file.read_text().splitlines()[0]) | {"method": "visual-only"}
    with flights_file.open("a") as handle:
        handle.write(json.dumps(foreign) + "\n")
    again = eval_flights("--out", str(tmp_path / "one"), "--report", "--json")
    assert again.returncode == 0, again.stderr
    assert "left out" in again.stderr
    assert json.loads((tmp_path / "one" / "flights.json").read_text()) == json.loads(written)

    # --only re-flies one of them bit-identically and records it for Foxglove.
    flight_id = sorted(a)[0][0]
    only = eval_flights(*common, "--out", str(tmp_path / "one"), "--only", flight_id)
    assert only.returncode == 0, only.stderr
    assert "identical to the run's row" in only.stdout
    recording = read(tmp_path / "one" / f"{flight_id}-ours.mcap")
    topics = {c.topic for c in recording.summary()}
    assert "trustnav/uav1/planner/trajectory" in topics and "trustnav/uav1/camera/rgbd" in topics


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--suite", "nowhere"], "unknown suite 'nowhere'"),
        (["--method", "teleport"], "unknown method 'teleport'"),
        (["--ablate", "courage"], "unknown ablation 'courage'"),
        (["--reliability-ckpt", "/nonexistent"], "--reliability-ckpt"),
    ],
)
def test_bad_arguments_end_in_one_error_line(args, message, tmp_path):
    result = eval_flights(*args, "--out", str(tmp_path / "run"), timeout=60)
    assert result.returncode == 2
    assert message in result.stderr
    assert "Traceback" not in result.stderr
    assert result.stderr.strip().startswith("error:")


def test_a_scene_file_that_does_not_parse_is_named(tmp_path):
    scenes = tmp_path / "scenes"
    scenes.mkdir()
    (scenes / "broken.json").write_text('{"name": "x", "bounds": [[0, 0, 0]]')
    result = eval_flights("--scene-files", str(scenes), "--out", str(tmp_path / "r"), timeout=60)
    assert result.returncode == 2
    assert "broken.json" in result.stderr and "not valid JSON" in result.stderr
    assert "Traceback" not in result.stderr


def test_a_folder_holding_a_run_is_not_overwritten(scenes, tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "run.json").write_text(json.dumps({"suite": "scene-files"}))
    result = eval_flights("--scene-files", str(scenes), "--out", str(out), timeout=60)
    assert result.returncode == 2 and "--resume" in result.stderr


def _workers(parent: psutil.Process) -> list[psutil.Process]:
    return [p for p in parent.children(recursive=True) if "spawn_main" in " ".join(p.cmdline())]


@pytest.mark.slow
def test_a_killed_worker_and_a_killed_run_lose_no_flight(scenes, tmp_path):
    """Kill the worker mid-flight: its flight is flown again by a new one. Kill the run after
    a flight finished: --resume keeps it and flies only the rest."""
    out = tmp_path / "run"
    args = ["--scene-files", str(scenes), "--flights", "2", "--timeout", "25", "--workers", "1"]
    process = subprocess.Popen(
        [*TRUSTNAV, "eval", "flights", *args, "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    parent = psutil.Process(process.pid)
    deadline = time.monotonic() + 120
    killed = False
    while time.monotonic() < deadline and not killed:
        workers = _workers(parent)
        # The flight pool's worker, once it is flying (it has loaded torch by then).
        if workers and workers[0].memory_info().rss > 400e6:
            time.sleep(3.0)
            os.kill(workers[0].pid, signal.SIGKILL)
            killed = True
        time.sleep(0.2)
    assert killed, "no worker seen"
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline:
        if (out / "flights.jsonl").is_file() and len(rows(out)) >= 1:
            break
        time.sleep(0.5)
    children = parent.children(recursive=True)
    process.kill()
    for child in children:
        child.kill()
    process.wait(timeout=30)
    first = rows(out)
    assert len(first) == 1 and not next(iter(first.values()))["error"]
    resumed = eval_flights(*args, "--out", str(out), "--resume")
    assert resumed.returncode == 0, resumed.stderr
    after = rows(out)
    assert len(after) == 2
    for key, row in first.items():
        assert after[key] == row
    assert all(not r["error"] for r in after.values())


@pytest.mark.slow
def test_ray_flies_the_same_flight(scenes, tmp_path):
    """--ray local: the same job on a local Ray cluster gives the same row as the local pool."""
    pytest.importorskip("ray")
    common = ["--scene-files", str(scenes), "--flights", "1", "--timeout", "25"]
    local = eval_flights(*common, "--workers", "1", "--out", str(tmp_path / "local"))
    assert local.returncode == 0, local.stderr
    on_ray = eval_flights(
        *common, "--workers", "1", "--ray", "local", "--out", str(tmp_path / "ray")
    )
    assert on_ray.returncode == 0, on_ray.stderr
    a, b = rows(tmp_path / "local"), rows(tmp_path / "ray")
    assert sorted(a) == sorted(b) and len(a) == 1
    for key in a:
        assert {f: a[key][f] for f in OUTCOME_FIELDS} == {f: b[key][f] for f in OUTCOME_FIELDS}
