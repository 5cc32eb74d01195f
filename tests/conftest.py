"""Fixtures shared by every test: a real zenoh router on a free loopback port, and bus settings."""

import pytest
from testutil import start_router

from trustnav_bus import BusSettings


@pytest.fixture
def router_endpoint():
    """A zenoh router process (trustnav_bus.router) on a free port; yields its endpoint."""
    with start_router() as endpoint:
        yield endpoint


@pytest.fixture
def bus_settings(router_endpoint):
    """Settings factory for sessions joining the fixture router."""

    def make(instance: str, **overrides) -> BusSettings:
        return BusSettings(connect=[router_endpoint], instance=instance, **overrides)

    return make
