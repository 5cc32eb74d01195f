"""The gateway service end to end: router, simulated Copter and gateway in one process, a relay
that can cut the link; commands, tracking, brake and hold, refusals (geofence, NaN, a wall in the
map), garbage and link loss."""

import json
import os
import socket
import time

import numpy as np
import pytest
from typer.testing import CliRunner

from trustnav_gateway.cli import vehicle_app
from trustnav_gateway.service import GATEWAY_STREAM_RATES_HZ
from trustnav_gateway.supervisor import SupervisorConfig
from trustnav_schemas import keys
from trustnav_schemas.messages import EsdfMap, Trajectory, VehicleCommand

from .conftest import Stack, UdpRelay, free_udp_port, mavlink_message_id, wait_until

NS = "uav1"
LOCAL_POSITION_NED = 32  # MAVLink message id


@pytest.fixture(scope="module")
def stack():
    gateway_port = free_udp_port()
    relay = UdpRelay(gateway_port)
    # Until test_00 lets it through, the vehicle's position never reaches the gateway.
    relay.drop = lambda datagram: mavlink_message_id(datagram) == LOCAL_POSITION_NED
    stack = Stack(
        f"udpin:127.0.0.1:{gateway_port}",
        f"udpout:127.0.0.1:{relay.port}",
        heartbeat_timeout_s=1.5,
        stream_rates_hz={**GATEWAY_STREAM_RATES_HZ, "HEARTBEAT": 4.0},
        supervisor=SupervisorConfig(geofence_min=(-5.0, -5.0, 0.0), geofence_max=(5.0, 5.0, 4.0)),
    )
    stack.relay = relay
    stack.states = stack.client.subscribe_latest(keys.VEHICLE_STATE.at(NS), monotonic=False)
    stack.events = []
    stack.client.subscribe(keys.VEHICLE_SAFETY.at(NS), stack.events.append, queue_size=1024)
    yield stack
    stack.close()
    relay.close()


def latest(stack, timeout=2.0):
    state = stack.states.get(timeout=timeout)
    assert state is not None, "no vehicle/state"
    return state


def wait_state(stack, predicate, timeout=8.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        state = stack.states.get(timeout=0.5)
        if state is not None and predicate(state):
            return state
    raise AssertionError(f"state condition not met within {timeout} s; last: {state}")


def send(stack, command_id, action, **fields):
    command = VehicleCommand(
        stamp_ns=time.time_ns(), command_id=command_id, action=action, source="test", **fields
    )
    return stack.client.request(keys.VEHICLE_COMMAND.at(NS), command, timeout=8.0)


def line_plan(start, velocity, stamp_ns, n=21, dt=0.1):
    t = np.arange(n)[:, None] * dt
    return Trajectory(
        stamp_ns=stamp_ns,
        planner="test",
        goal_id=1,
        dt_s=dt,
        waypoints=(np.asarray(start) + t * np.asarray(velocity)).astype(np.float32),
        velocities=np.repeat(np.asarray(velocity, np.float32)[None], n, axis=0),
    )


def test_00_no_state_before_the_autopilot_reports_a_position(stack):
    wait_until(lambda: stack.relay.vehicle is not None, timeout=8.0)  # the vehicle is talking
    assert stack.states.get(timeout=1.5) is None  # heartbeats, attitude... but no made-up pose
    stack.relay.drop = None
    state = wait_state(stack, lambda s: s.link.connected)
    assert state.pose.position == pytest.approx((0.0, 0.0, 0.0), abs=1e-3)  # the sim's real one


def test_01_state_before_flight(stack):
    state = wait_state(stack, lambda s: s.link.connected)
    assert state.mode == "STABILIZE" and not state.armed and state.landed
    assert state.supervisor == "idle: disarmed"
    assert state.battery_voltage_v == pytest.approx(16.8, abs=0.05)
    assert state.pose.position == pytest.approx((0.0, 0.0, 0.0), abs=1e-3)


def test_02_commands_and_takeoff(stack):
    land = send(stack, 1, "set_mode", mode="LAND")
    assert land.accepted and land.result == "MAV_RESULT_ACCEPTED"
    wait_state(stack, lambda s: s.mode == "LAND")
    refused = send(stack, 2, "arm")
    assert not refused.accepted and refused.result == "MAV_RESULT_FAILED"
    assert "Mode not armable" in refused.message  # the autopilot's STATUSTEXT, passed on
    bad_mode = send(stack, 3, "set_mode", mode="WARP")
    assert bad_mode.result == "REFUSED" and "unknown Copter mode" in bad_mode.message
    assert send(stack, 4, "hold").result == "REFUSED"  # not flying
    takeoff = send(stack, 5, "takeoff", altitude_m=1.5)
    assert takeoff.accepted, takeoff
    state = wait_state(
        stack, lambda s: s.supervisor == "holding: no plan" and s.pose.position[2] > 1.3
    )
    assert state.mode == "GUIDED" and state.armed and not state.landed
    wait_state(
        stack, lambda s: abs(s.pose.position[2] - 1.5) < 0.1 and np.linalg.norm(s.velocity) < 0.05
    )


def test_03_tracking_then_stale_plan_brakes_and_holds(stack):
    publisher = stack.client.publisher(keys.PLANNER_TRAJECTORY.at(NS))
    start = np.array(latest(stack).pose.position)
    velocity = np.array([0.0, 0.8, 0.0])  # north
    t0 = time.time_ns()
    errors = []
    while time.time_ns() - t0 < 2.5e9:
        now = time.time_ns()
        origin = start + velocity * (now - t0) * 1e-9
        publisher.put(line_plan(origin, velocity, now))
        state = stack.states.get(timeout=0.2)
        if state is not None and state.supervisor == "tracking":
            expected = start + velocity * (state.stamp_ns - t0) * 1e-9
            errors.append(np.linalg.norm(np.array(state.pose.position) - expected))
        time.sleep(0.1)
    last_publish = time.monotonic()
    assert len(errors) > 10 and np.sqrt(np.mean(np.square(errors[5:]))) < 0.2
    held = wait_state(stack, lambda s: s.supervisor.startswith("holding: stale plan"), timeout=2.0)
    assert time.monotonic() - last_publish < 0.9
    wait_state(stack, lambda s: np.linalg.norm(s.velocity) < 0.1, timeout=2.0)
    assert time.monotonic() - last_publish < 1.6
    brakes = [e for e in stack.events if e.decision == "brake"]
    assert brakes and "stale plan" in brakes[-1].reason
    assert held.pose.position[1] > start[1] + 1.5


def test_04_geofence_and_nan_plans_are_refused_with_the_reason(stack):
    publisher = stack.client.publisher(keys.PLANNER_TRAJECTORY.at(NS))
    here = np.array(latest(stack).pose.position)
    stack.events.clear()
    # 1 m/s straight east for 20 s: within every limit but the 5 m geofence.
    through_fence = line_plan(here, (1.0, 0.0, 0.0), time.time_ns(), n=201)
    publisher.put(through_fence)
    assert wait_until(lambda: any(e.decision == "reject" for e in stack.events), 2.0)
    reject = next(e for e in stack.events if e.decision == "reject")
    assert "outside the geofence" in reject.reason and "speed" not in reject.reason
    assert reject.trajectory_stamp_ns == through_fence.stamp_ns
    nan_plan = line_plan(here, (0.5, 0.0, 0.0), time.time_ns())
    nan_plan.waypoints[3:, 0] = np.nan
    stack.events.clear()
    publisher.put(Trajectory.model_construct(**dict(nan_plan)))
    assert wait_until(lambda: any(e.decision == "reject" for e in stack.events), 2.0)
    reject = next(e for e in stack.events if e.decision == "reject")
    assert "undecodable" in reject.reason and "NaN" in reject.reason
    state = wait_state(stack, lambda s: s.supervisor.startswith("holding: plan rejected"))
    assert np.linalg.norm(np.array(state.pose.position) - here) < 0.2  # did not move


def test_04b_a_plan_through_an_occupied_voxel_is_refused(stack):
    here = np.array(latest(stack).pose.position)
    status = stack.gateway_node.status()
    assert status.notes["occupancy"] == "off: no map" and status.state == "degraded"
    # A wall 1 m east of the vehicle on a grid around it, as the mapping would publish it.
    shape, resolution = (40, 40, 30), 0.1
    origin = here - resolution * np.array([20, 20, 15])
    hard = np.full(shape, 1.0, dtype=np.float16)
    hard[30] = -0.1  # x = here + 1.0 m
    stack.client.publisher(keys.MAPPING_ESDF.at(NS)).put(
        EsdfMap(
            stamp_ns=time.time_ns(),
            source_frame_id=0,
            origin=tuple(origin),
            resolution_m=resolution,
            truncation_m=2.0,
            hard=hard,
            soft=hard.copy(),
            observed=np.ones(shape, np.uint8),
            used_reliability=True,
        )
    )
    assert wait_until(lambda: stack.gateway.supervisor.occupancy == "on", 2.0)
    stack.events.clear()
    through_wall = line_plan(here, (1.0, 0.0, 0.0), time.time_ns())
    stack.client.publisher(keys.PLANNER_TRAJECTORY.at(NS)).put(through_wall)
    assert wait_until(lambda: any(e.decision == "reject" for e in stack.events), 2.0)
    reject = next(e for e in stack.events if e.decision == "reject")
    assert reject.trajectory_stamp_ns == through_wall.stamp_ns
    assert "enters an occupied voxel between waypoints 9 and 10" in reject.reason
    state = wait_state(stack, lambda s: "enters an occupied voxel" in s.supervisor)
    assert state.supervisor.startswith("holding: plan rejected")
    assert np.linalg.norm(np.array(state.pose.position) - here) < 0.2  # did not move
    assert wait_until(
        lambda: stack.gateway_node.status().counters.get("plans_refused_occupied") == 1, 2.0
    )
    assert stack.gateway_node.status().notes["occupancy"] == "on"


def test_05_garbage_on_command_key_and_link_does_not_stop_it(stack):
    session = stack.client.session
    command_key = keys.VEHICLE_COMMAND.at(NS).expr
    rng = np.random.default_rng(0)
    for _ in range(20):
        session.put(command_key, rng.bytes(int(rng.integers(1, 300))))
    replies = list(session.get(command_key, payload=b"\x93garbage", timeout=2.0))
    assert replies and replies[0].err is not None  # an error reply, not silence
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as noise:
        for _ in range(50):
            noise.sendto(
                os.urandom(int(rng.integers(1, 600))),
                ("127.0.0.1", stack.gateway.link._conn.port.getsockname()[1]),
            )
    assert wait_until(lambda: stack.gateway.link.counters.malformed > 0, 3.0)

    def decode_errors():
        return stack.gateway_node.status().streams[command_key].decode_errors

    assert wait_until(lambda: decode_errors() >= 21, 5.0), decode_errors()  # 20 puts + 1 query
    # Still commanding and still connected.
    assert send(stack, 6, "set_mode", mode="GUIDED").accepted
    assert latest(stack).link.connected


def test_06_link_loss_is_reported_and_hold_is_commanded_on_recovery(stack):
    stack.events.clear()
    stack.relay.cut.set()
    wait_state(stack, lambda s: s.supervisor.startswith("link lost") and not s.link.connected, 4.0)
    stack.relay.cut.clear()
    state = wait_state(stack, lambda s: s.supervisor == "holding: link recovered", 4.0)
    assert state.link.connected

    def decisions():
        return [(e.decision, e.reason.split(":")[0]) for e in stack.events]

    assert wait_until(lambda: ("hold", "link recovered") in decisions(), 2.0), decisions()
    assert ("hold", "link lost") in decisions()


def test_07_cli_hold_and_pattern(stack):
    runner = CliRunner()
    connect = ["--connect", stack.endpoint]
    missing = runner.invoke(vehicle_app, ["arm", "--namespace", "uav9", "--timeout", "1", *connect])
    assert missing.exit_code == 1 and json.loads(missing.stdout)["result"] == "NO_GATEWAY"
    result = runner.invoke(vehicle_app, ["hold", *connect])
    assert result.exit_code == 0, result.output
    wait_state(stack, lambda s: s.supervisor == "holding: commanded")
    assert runner.invoke(vehicle_app, ["mode", "GUIDED", *connect]).exit_code == 0
    result = runner.invoke(
        vehicle_app, ["pattern", "line", "--size", "1", "--speed", "0.5", *connect]
    )
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout.strip().splitlines()[-1])
    # Everything shares one interpreter here (sim physics, gateway, bus, the CLI): the RMS bound
    # is the acceptance one, the max is looser than with separate processes.
    assert report["rms_error_m"] < 0.2 and report["max_error_m"] < 0.6
    assert report["hold_after_s"] is not None and report["hold_after_s"] < 1.5
    probes = {r["probe"]: r["reason"] for r in report["rejected"]}
    assert "outside the geofence" in probes["geofence"]
    assert "NaN" in probes["nan"]
    assert None not in probes  # none of the pattern's own plans was refused
