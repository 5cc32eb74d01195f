"""The simulated Copter: modes, arming checks, takeoff, setpoint type_mask semantics, guided timeout,
landing, message intervals and noise, on the pure core and once over a real UDP socket."""

import math
import socket
import threading
import time

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from trustnav_sim.mavlink_vehicle import (
    BRAKE,
    GUIDED,
    LAND,
    LOITER,
    RTL,
    MavlinkVehicle,
    SimCopter,
    SimVehicleConfig,
    target_from_setpoint,
)

GCS = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)


def command(number, *params):
    values = [float(p) for p in params] + [0.0] * (7 - len(params))
    message = mavlink.MAVLink_command_long_message(1, 1, number, 0, *values)
    # Round-trip through the wire format so source ids are set as on a real link.
    return GCS.parse_char(message.pack(GCS))


def setpoint(mask, p=(0, 0, 0), v=(0, 0, 0), a=(0, 0, 0), yaw=0.0):
    message = mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, mask, *p, *v, *a, yaw, 0.0
    )
    return GCS.parse_char(message.pack(GCS))


def acks(copter):
    out = [m for m in copter.telemetry() if m.get_type() == "COMMAND_ACK"]
    return [(m.command, m.result) for m in out]


def fly(copter, seconds, dt=0.005, each=None):
    for _ in range(round(seconds / dt)):
        copter.step(dt)
        if each is not None:
            each(copter)


def airborne(altitude=1.5):
    copter = SimCopter()
    copter.handle(command(mavlink.MAV_CMD_DO_SET_MODE, 1, GUIDED))
    copter.handle(command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1))
    copter.handle(command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, altitude))
    fly(copter, 4.0)
    copter.telemetry()
    return copter


def test_arming_checks_and_takeoff():
    copter = SimCopter()
    copter.handle(command(mavlink.MAV_CMD_DO_SET_MODE, 1, LAND))
    copter.handle(command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1))
    # Takeoff before arming in GUIDED is refused too.
    copter.handle(command(mavlink.MAV_CMD_DO_SET_MODE, 1, GUIDED))
    copter.handle(command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1.5))
    copter.handle(command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1))
    copter.handle(command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1.5))
    assert acks(copter) == [
        (176, mavlink.MAV_RESULT_ACCEPTED),
        (400, mavlink.MAV_RESULT_FAILED),  # LAND is not armable
        (176, mavlink.MAV_RESULT_ACCEPTED),
        (22, mavlink.MAV_RESULT_FAILED),  # not armed
        (400, mavlink.MAV_RESULT_ACCEPTED),
        (22, mavlink.MAV_RESULT_ACCEPTED),
    ]
    assert copter.landed_state == mavlink.MAV_LANDED_STATE_TAKEOFF
    fly(copter, 4.0)
    assert copter.state.position[2] == pytest.approx(1.5, abs=0.12)
    assert copter.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR
    # A second takeoff in the air and a disarm in the air are refused.
    copter.handle(command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3.0))
    copter.handle(command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0))
    assert acks(copter) == [(22, mavlink.MAV_RESULT_FAILED), (400, mavlink.MAV_RESULT_FAILED)]
    assert copter.armed


def test_type_mask_groups_become_tracking_targets_in_enu():
    target = target_from_setpoint(setpoint(0x0DF8, p=(2.0, 1.0, -1.5)))
    assert np.allclose(target.position, (1.0, 2.0, 1.5))
    assert target.velocity is None and target.acceleration is None and target.yaw is None
    target = target_from_setpoint(setpoint(0x0800, p=(0, 0, -1), v=(1.0, 0, 0), yaw=0.0))
    assert np.allclose(target.velocity, (0.0, 1.0, 0.0)) and target.yaw == pytest.approx(
        math.pi / 2
    )
    assert target_from_setpoint(setpoint(0x0C00 | 0x0200)) is None  # force bit
    assert target_from_setpoint(setpoint(0x0DF8, p=(math.nan, 0, 0))) is None
    # A NaN in an ignored field does not matter.
    assert target_from_setpoint(setpoint(0x0DC7, v=(0.5, 0, 0), a=(math.nan, 0, 0))) is not None


def test_position_setpoint_is_flown_and_held_past_the_guided_timeout():
    copter = airborne()
    copter.handle(setpoint(0x0DF8, p=(1.0, 2.0, -1.5)))
    fly(copter, 5.0)
    assert np.allclose(copter.state.position, (2.0, 1.0, 1.5), atol=0.05)
    assert copter.counters["guided_timeouts"] == 1  # position targets persist after the timeout


def test_velocity_setpoint_stops_after_the_guided_timeout():
    copter = airborne()
    copter.handle(setpoint(0x0DC7, v=(0.0, 1.0, 0.0)))  # velocity only: 1 m/s east
    fly(copter, 2.0)
    assert copter.state.velocity[0] == pytest.approx(1.0, abs=0.1)
    fly(copter, 3.0)
    assert np.linalg.norm(copter.state.velocity) < 0.05
    assert copter.counters["guided_timeouts"] == 1
    x_stopped = copter.state.position[0]
    fly(copter, 1.0)
    assert copter.state.position[0] == pytest.approx(x_stopped, abs=0.02)


def test_setpoints_are_ignored_outside_guided_or_on_the_ground():
    copter = SimCopter()
    copter.handle(setpoint(0x0DF8, p=(1.0, 0, -1)))
    assert copter.counters["setpoints_ignored"] == 1
    copter = airborne()
    copter.handle(command(mavlink.MAV_CMD_DO_SET_MODE, 1, LOITER))
    copter.handle(setpoint(0x0DF8, p=(3.0, 0, -1)))
    fly(copter, 2.0)
    assert copter.counters["setpoints_ignored"] == 1
    assert np.linalg.norm(copter.state.position[:2]) < 0.05


def test_land_descends_and_disarms_and_brake_stops():
    copter = airborne()
    copter.handle(setpoint(0x0DC7, v=(1.0, 0.0, 0.0)))
    fly(copter, 1.5)
    copter.handle(command(mavlink.MAV_CMD_DO_SET_MODE, 1, BRAKE))
    fly(copter, 1.5)
    assert np.linalg.norm(copter.state.velocity) < 0.05
    copter.handle(command(mavlink.MAV_CMD_NAV_LAND))
    assert copter.landed_state == mavlink.MAV_LANDED_STATE_LANDING
    fly(copter, 4.0)
    assert copter.state.position[2] == pytest.approx(0.0, abs=0.01)
    assert not copter.armed and copter.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND


def test_rtl_returns_home_and_lands():
    copter = airborne(altitude=1.0)
    copter.handle(setpoint(0x0DF8, p=(0.0, 2.0, -1.0)))
    fly(copter, 3.0)
    copter.handle(command(mavlink.MAV_CMD_DO_SET_MODE, 1, RTL))
    fly(copter, 10.0)
    assert np.linalg.norm(copter.state.position) < 0.25 and not copter.armed


def test_message_intervals_telemetry_frames_and_unknown_input():
    copter = SimCopter(SimVehicleConfig(start_position=(1.0, 2.0, 0.0), start_yaw_rad=0.0))
    copter.handle(
        command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, 20000)
    )
    copter.handle(command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 999999, 20000))
    copter.handle(command(31000))  # a command it does not know
    copter.handle(GCS.parse_char(mavlink.MAVLink_param_request_list_message(1, 1).pack(GCS)))
    sent = []
    fly(copter, 1.0, each=lambda c: sent.extend(c.telemetry()))
    assert [(m.command, m.result) for m in sent if m.get_type() == "COMMAND_ACK"] == [
        (511, mavlink.MAV_RESULT_ACCEPTED),
        (511, mavlink.MAV_RESULT_FAILED),
        (31000, mavlink.MAV_RESULT_UNSUPPORTED),
    ]
    kinds = [m.get_type() for m in sent]
    assert 49 <= kinds.count("ATTITUDE") <= 51  # 50 Hz as requested
    assert 3 <= kinds.count("LOCAL_POSITION_NED") <= 5  # 4 Hz default
    assert copter.counters["ignored"] == 1
    position = next(m for m in sent if m.get_type() == "LOCAL_POSITION_NED")
    assert (position.x, position.y, position.z) == pytest.approx((2.0, 1.0, 0.0), abs=1e-6)
    attitude = next(m for m in sent if m.get_type() == "ATTITUDE")
    assert attitude.yaw == pytest.approx(math.pi / 2, abs=1e-6)  # facing east
    heartbeat = next(m for m in sent if m.get_type() == "HEARTBEAT")
    assert heartbeat.type == mavlink.MAV_TYPE_QUADROTOR
    assert heartbeat.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA


def test_over_udp_with_noise():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    gcs = mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{port}", source_system=1, source_component=191, dialect="ardupilotmega"
    )
    vehicle = MavlinkVehicle(f"udpout:127.0.0.1:{port}")
    thread = threading.Thread(target=vehicle.run, daemon=True)
    thread.start()
    try:
        assert gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=3.0) is not None
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as noise:
            sim_address = next(iter(gcs.clients))
            for payload in (bytes(range(256)) * 2, b"\xfd\x09" + b"\x00" * 5, b"\xfe" * 40):
                noise.sendto(payload, sim_address)
        gcs.mav.command_long_send(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, GUIDED, 0, 0, 0, 0, 0)
        ack = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=3.0)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
        assert ack.target_component == 191
        end = time.monotonic() + 3.0
        while vehicle.snapshot()[1] != GUIDED and time.monotonic() < end:
            time.sleep(0.05)
        assert vehicle.snapshot()[1] == GUIDED
        assert vehicle.counters["malformed"] > 0
    finally:
        vehicle.stop()
        thread.join(timeout=3.0)
        gcs.close()


def test_cli_runs_the_vehicle_for_a_while_and_rejects_bad_start():
    import typer
    from typer.testing import CliRunner

    from trustnav_sim.cli_vehicle import register

    app = typer.Typer()
    register(app)
    app.command("noop")(lambda: None)  # a second command keeps `vehicle` a subcommand
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as listener:
        listener.bind(("127.0.0.1", 0))
        listener.settimeout(3.0)
        port = listener.getsockname()[1]
        runner = CliRunner()
        result = runner.invoke(
            app, ["vehicle", "--mavlink", f"udpout:127.0.0.1:{port}", "--duration", "1.5"]
        )
        assert result.exit_code == 0, result.output
        data, _ = listener.recvfrom(4096)
    assert mavlink.MAVLink(None).parse_char(data).get_type() == "HEARTBEAT"
    bad = runner.invoke(app, ["vehicle", "--start", "1,2", "--duration", "0.2"])
    assert bad.exit_code != 0 and "X,Y,Z" in bad.output
