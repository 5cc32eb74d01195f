"""Fixtures shared by every test: a real zenoh router on a free loopback port, and bus settings."""

import socket
import subprocess
import sys
import time

import pytest

from trustnav_bus import BusSettings


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for_port(port: int, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.05)
    raise TimeoutError(f"nothing listens on 127.0.0.1:{port} after {timeout} s")


@pytest.fixture
def router_endpoint():
    """A zenoh router process (trustnav_bus.router) on a free port; yields its endpoint."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    process = subprocess.Popen([sys.executable, "-m", "trustnav_bus.router", "--listen", endpoint])
    try:
        wait_for_port(port)
        yield endpoint
    finally:
        process.terminate()
        try:
            process.wait(timeout=5)
        except subprocess.TimeoutExpired:
            process.kill()


@pytest.fixture
def bus_settings(router_endpoint):
    """Settings factory for sessions joining the fixture router."""

    def make(instance: str, **overrides) -> BusSettings:
        return BusSettings(connect=[router_endpoint], instance=instance, **overrides)

    return make
