"""Fixtures shared by every test: a real zenoh router on a free loopback port, and bus settings."""

import subprocess
import sys

import pytest
from testutil import free_port, wait_for_port

from trustnav_bus import BusSettings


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
