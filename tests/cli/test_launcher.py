"""`trustnav up`: starts the router and services as processes, restarts crashes, stops cleanly."""

import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import psutil
from testutil import free_port, wait_for_port, wait_until

from trustnav.launcher import Launcher, ServiceEntry, UpConfig
from trustnav_bus import BusSettings, Node
from trustnav_schemas import keys

PEER = Path(__file__).parents[1] / "bus" / "peer.py"


def test_crashing_process_is_restarted_with_backoff():
    crash = ServiceEntry(
        name="crasher",
        command=[sys.executable, "-c", "import sys, time; time.sleep(0.2); sys.exit(3)"],
    )
    steady = ServiceEntry(
        name="steady", command=[sys.executable, "-c", "import time; time.sleep(60)"]
    )
    config = UpConfig(
        router={"enabled": False}, services=[crash, steady], backoff_initial_s=0.2, stop_grace_s=2
    )
    launcher = Launcher(config)
    thread = threading.Thread(target=launcher.run, kwargs={"poll_s": 0.05})
    thread.start()
    try:
        crasher = launcher.processes[0]
        assert wait_until(lambda: crasher.restarts >= 3, timeout=10)
        assert set(crasher.exit_codes) == {3}
        assert crasher.backoff_s >= 0.8  # 0.2, 0.4, 0.8: doubling
        steady_process = launcher.processes[1]
        assert steady_process.restarts == 0 and steady_process.process.poll() is None
        pid = steady_process.process.pid
    finally:
        launcher.stop()
        thread.join(timeout=10)
    assert not thread.is_alive()
    assert not psutil.pid_exists(pid) or psutil.Process(pid).status() == psutil.STATUS_ZOMBIE


def _write_config(tmp_path: Path, endpoint: str) -> Path:
    config = {
        "router": {"listen": [endpoint]},
        "services": [{"name": "holder", "command": [sys.executable, str(PEER), "hold", endpoint]}],
    }
    path = tmp_path / "up.json"
    path.write_text(json.dumps(config))
    return path


def _children(process: subprocess.Popen) -> list[psutil.Process]:
    return psutil.Process(process.pid).children(recursive=True)


def test_children_get_one_numeric_thread_unless_the_caller_chose():
    entry = ServiceEntry(name="child", command=[sys.executable, "-c", "pass"])
    config = UpConfig(router={"enabled": False}, services=[entry])
    quiet = Launcher(config, env={"PATH": "/usr/bin"})
    assert quiet.processes[0].env["OMP_NUM_THREADS"] == "1"
    assert quiet.processes[0].env["OPENBLAS_NUM_THREADS"] == "1"
    chosen = Launcher(config, env={"OMP_NUM_THREADS": "4"})
    assert chosen.processes[0].env["OMP_NUM_THREADS"] == "4"


def test_up_runs_router_and_services_and_ctrl_c_stops_all(tmp_path):
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    up = subprocess.Popen(
        [sys.executable, "-m", "trustnav", "up", "--config", str(_write_config(tmp_path, endpoint))]
    )
    try:
        wait_for_port(port, timeout=20)
        token = keys.health_token("uav1", "peer", "peer-hold")
        with Node(
            "watcher", BusSettings(connect=[endpoint], instance="watcher"), handle_signals=False
        ) as node:
            assert wait_until(
                lambda: any(r.ok for r in node.session.liveliness().get(token, timeout=0.5))
            )
        children = _children(up)
        assert len(children) >= 2
        started = time.monotonic()
        up.send_signal(signal.SIGINT)
        assert up.wait(timeout=10) == 0
        assert time.monotonic() - started < 6
        _gone, alive = psutil.wait_procs(children, timeout=5)
        assert not alive, f"orphans left: {alive}"
    finally:
        if up.poll() is None:
            up.kill()


def test_children_die_with_a_killed_supervisor(tmp_path):
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    up = subprocess.Popen(
        [sys.executable, "-m", "trustnav", "up", "--config", str(_write_config(tmp_path, endpoint))]
    )
    wait_for_port(port, timeout=20)
    assert wait_until(lambda: len(_children(up)) >= 2)
    children = _children(up)
    up.kill()
    up.wait()
    _gone, alive = psutil.wait_procs(children, timeout=10)
    assert not alive, f"orphans left after SIGKILL of the launcher: {alive}"


def test_unknown_service_is_refused_with_the_installed_list():
    result = subprocess.run(
        [sys.executable, "-m", "trustnav", "up", "--service", "teleporter"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 2 and "teleporter" in result.stderr and "installed" in result.stderr


def test_bad_config_file_is_named(tmp_path):
    path = tmp_path / "up.json"
    path.write_text(json.dumps({"services": [{"name": "x", "colour": "red"}]}))
    result = subprocess.run(
        [sys.executable, "-m", "trustnav", "up", "--config", str(path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 2 and "colour" in result.stderr
