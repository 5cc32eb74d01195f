"""Interop: MAVProxy (a third-party MAVLink stack) routes between the simulated Copter and the
gateway, all as separate processes; the acceptance flight runs through it with the real CLI."""

import contextlib
import json
import os
import shutil
import subprocess
import sys
import threading
from pathlib import Path

import pytest
import zenoh

from trustnav_bus.router import router_config
from trustnav_schemas import codec, keys
from trustnav_schemas.messages import VehicleState

from .conftest import free_tcp_port, free_udp_port

MAVPROXY = Path(sys.executable).parent / "mavproxy.py"
pytestmark = pytest.mark.skipif(
    not MAVPROXY.exists() and shutil.which("mavproxy.py") is None, reason="MAVProxy not installed"
)
pytest.importorskip("trustnav_sim.mavlink_vehicle")


def trustnav(*args, env, timeout=60.0):
    done = subprocess.run(
        [sys.executable, "-m", "trustnav", *args],
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    return (
        done.returncode,
        done.stdout.strip().splitlines()[-1] if done.stdout.strip() else "",
        done.stderr,
    )


def test_takeoff_square_hold_and_refusals_through_mavproxy(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    vehicle_port, gateway_port = free_udp_port(), free_udp_port()
    env = {**os.environ, "TRUSTNAV_BUS_CONNECT": json.dumps([endpoint])}
    processes = []
    connected = threading.Event()

    def on_state(sample):
        if codec.decode(sample.payload.to_bytes(), VehicleState).link.connected:
            connected.set()

    with zenoh.open(router_config([endpoint])) as router, contextlib.ExitStack() as logs:
        logs.callback(
            router.declare_subscriber(keys.VEHICLE_STATE.at("uav1").expr, on_state).undeclare
        )

        def log(name):
            return logs.enter_context(open(tmp_path / f"{name}.log", "w"))

        try:
            processes.append(
                subprocess.Popen(
                    [
                        str(MAVPROXY) if MAVPROXY.exists() else "mavproxy.py",
                        f"--master=udpin:127.0.0.1:{vehicle_port}",
                        f"--out=udpout:127.0.0.1:{gateway_port}",
                        "--daemon",
                        "--non-interactive",
                    ],
                    cwd=tmp_path,
                    stdout=log("mavproxy"),
                    stderr=subprocess.STDOUT,
                )
            )
            for name, args in (
                ("sim", ["sim", "vehicle", "--mavlink", f"udpout:127.0.0.1:{vehicle_port}"]),
                (
                    "gateway",
                    ["service", "vehicle_gateway", "--mavlink", f"udpin:127.0.0.1:{gateway_port}"],
                ),
            ):
                processes.append(
                    subprocess.Popen(
                        [sys.executable, "-m", "trustnav", *args],
                        env=env,
                        stdout=subprocess.DEVNULL,
                        stderr=log(name),
                    )
                )
            # MAVProxy waits for the vehicle's heartbeat before it routes anything.
            assert connected.wait(30.0), (tmp_path / "gateway.log").read_text()[-2000:]

            code, out, err = trustnav("vehicle", "takeoff", "1.5", "-c", endpoint, env=env)
            assert code == 0, (out, err, (tmp_path / "gateway.log").read_text()[-2000:])
            takeoff = json.loads(out)
            assert takeoff["accepted"] and abs(takeoff["altitude_m"] - 1.5) < 0.2

            code, out, err = trustnav(
                "vehicle", "pattern", "square", "--size", "2", "-c", endpoint, env=env, timeout=90
            )
            assert code == 0, err[-2000:]
            report = json.loads(out)
            assert report["rms_error_m"] <= 0.2
            assert report["hold_after_s"] is not None and report["hold_after_s"] <= 1.2
            assert report["hold_drift_m"] < 0.05
            probes = {r["probe"]: r["reason"] for r in report["rejected"]}
            assert "outside the geofence" in probes["geofence"] and "NaN" in probes["nan"]
            assert None not in probes
            assert all(p.poll() is None for p in processes), "a process died"
        finally:
            for process in processes:
                process.terminate()
            for process in processes:
                try:
                    process.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    process.kill()
