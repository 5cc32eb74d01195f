"""Shared helpers for the gateway tests: free ports and a raw MAVLink peer playing the vehicle."""

import os
import socket

import pytest

os.environ.setdefault("MAVLINK20", "1")


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@pytest.fixture
def udp_port() -> int:
    return free_udp_port()


@pytest.fixture
def tcp_port() -> int:
    return free_tcp_port()
