"""Active/standby: the live instance with the smallest id leads; a killed leader is replaced."""

import subprocess
import sys
from pathlib import Path

from testutil import wait_until

from trustnav_bus import Node

PEER = Path(__file__).with_name("peer.py")


def test_standby_takes_over_when_the_leader_is_killed(router_endpoint, bus_settings):
    with Node("planner", bus_settings("planner-b"), handle_signals=False) as node:
        election = node.leadership("uav1")
        assert wait_until(election.is_leader)  # alone: leads
        leader = subprocess.Popen(
            [sys.executable, str(PEER), "hold", router_endpoint, "planner", "planner-a"],
            stdout=subprocess.PIPE,
            text=True,
        )
        assert leader.stdout.readline().strip() == "ready"
        assert wait_until(lambda: not election.is_leader())
        assert election.leader() == "planner-a"
        assert election.instances() == ["planner-a", "planner-b"]
        leader.kill()
        leader.wait()
        assert wait_until(election.is_leader, timeout=20)
        assert node.status().notes["role:uav1"] == "active"


def test_other_namespaces_and_services_do_not_count(router_endpoint, bus_settings):
    with Node(
        "planner", bus_settings("planner-z", namespaces=["uav2"]), handle_signals=False
    ) as node:
        election = node.leadership("uav2")
        other = subprocess.Popen(
            [sys.executable, str(PEER), "hold", router_endpoint, "mapping", "a-mapping"],
            stdout=subprocess.PIPE,
            text=True,
        )
        try:
            assert other.stdout.readline().strip() == "ready"
            assert election.is_leader() and election.instances() == ["planner-z"]
        finally:
            other.terminate()
            other.wait(timeout=10)
