"""MAVLink <-> contract mapping on constructed messages: telemetry in, commands out, ACKs back."""

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from trustnav_gateway import protocol
from trustnav_gateway.protocol import CommandRefused, StateTracker, command_steps
from trustnav_schemas.messages import LinkHealth, VehicleCommand

TARGET = (1, 1)
LINK = LinkHealth(connected=True, heartbeat_age_s=0.1, messages_received=10, messages_dropped=0)


def heartbeat(custom_mode, armed):
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
        mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0
    )
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, base, custom_mode, 4, 3
    )


def test_telemetry_becomes_an_enu_flu_vehicle_state():
    tracker = StateTracker()
    # 2 m north, 1 m east, 1.5 m up, moving north at 0.5 m/s and climbing at 0.2 m/s.
    tracker.update(mavlink.MAVLink_local_position_ned_message(100, 2.0, 1.0, -1.5, 0.5, 0.0, -0.2))
    # Level, heading east (NED yaw pi/2), yawing clockwise at 0.1 rad/s.
    tracker.update(mavlink.MAVLink_attitude_message(100, 0.0, 0.0, math.pi / 2, 0.0, 0.0, 0.1))
    tracker.update(
        mavlink.MAVLink_sys_status_message(0, 0, 0, 500, 15800, 1200, 76, 0, 0, 0, 0, 0, 0)
    )
    tracker.update(heartbeat(4, armed=True))
    tracker.update(mavlink.MAVLink_extended_sys_state_message(0, mavlink.MAV_LANDED_STATE_IN_AIR))
    state = tracker.vehicle_state(123, LINK, "tracking")
    assert state.pose.position == pytest.approx((1.0, 2.0, 1.5))
    assert state.velocity == pytest.approx((0.0, 0.5, 0.2))
    assert state.pose.orientation == pytest.approx((1.0, 0.0, 0.0, 0.0))  # east = ENU identity
    assert state.angular_velocity == pytest.approx((0.0, 0.0, -0.1))  # clockwise = negative FLU z
    assert (state.mode, state.armed, state.landed) == ("GUIDED", True, False)
    assert state.battery_voltage_v == pytest.approx(15.8)
    assert state.battery_remaining == pytest.approx(0.76)
    assert tracker.flying


def test_unknown_values_and_landed_fallbacks():
    tracker = StateTracker()
    tracker.update(mavlink.MAVLink_sys_status_message(0, 0, 0, 0, 0xFFFF, -1, -1, 0, 0, 0, 0, 0, 0))
    assert tracker.battery_voltage_v is None and tracker.battery_remaining is None
    tracker.update(heartbeat(99, armed=False))
    assert tracker.mode == "MODE_99" and tracker.landed and not tracker.flying
    # Without EXTENDED_SYS_STATE: armed and above 0.3 m counts as flying.
    tracker.update(heartbeat(4, armed=True))
    tracker.update(mavlink.MAVLink_local_position_ned_message(0, 0.0, 0.0, -1.0, 0, 0, 0))
    assert tracker.flying and not tracker.landed
    tracker.update(mavlink.MAVLink_extended_sys_state_message(0, mavlink.MAV_LANDED_STATE_TAKEOFF))
    assert not tracker.flying and not tracker.landed
    # A NaN position is not taken.
    tracker.update(mavlink.MAVLink_local_position_ned_message(0, float("nan"), 0, 0, 0, 0, 0))
    assert np.allclose(tracker.position, (0.0, 0.0, 1.0))


def command(action, **fields):
    return VehicleCommand(stamp_ns=1, command_id=7, action=action, **fields)


def test_command_steps_for_each_action():
    arm = command_steps(command("arm"), "STABILIZE", False, TARGET)
    assert [(s.command, s.message.param1) for s in arm] == [(400, 1.0)]
    assert command_steps(command("disarm"), "GUIDED", True, TARGET)[0].message.param1 == 0.0
    assert [s.command for s in command_steps(command("land"), "GUIDED", True, TARGET)] == [21]
    takeoff = command_steps(command("takeoff", altitude_m=1.5), "STABILIZE", False, TARGET)
    assert [s.command for s in takeoff] == [176, 400, 22]
    assert takeoff[0].message.param2 == 4.0  # GUIDED
    assert takeoff[0].message.param1 == mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert takeoff[2].message.param7 == 1.5
    already = command_steps(command("takeoff", altitude_m=2.0), "GUIDED", True, TARGET)
    assert [s.command for s in already] == [22]
    assert command_steps(command("hold"), "GUIDED", True, TARGET) == []
    assert command_steps(command("hold"), "LOITER", True, TARGET)[0].message.param2 == 4.0
    brake = command_steps(command("set_mode", mode="brake"), "GUIDED", True, TARGET)
    assert (brake[0].command, brake[0].message.param2) == (176, 17.0)
    with pytest.raises(CommandRefused, match="unknown Copter mode 'WARP'"):
        command_steps(command("set_mode", mode="WARP"), "GUIDED", True, TARGET)
    for name, number in [("STABILIZE", 0), ("GUIDED", 4), ("LOITER", 5), ("RTL", 6), ("LAND", 9)]:
        assert protocol.COPTER_MODES[name] == number


def test_acks_become_command_results():
    step = command_steps(command("arm"), "GUIDED", False, TARGET)[0]
    denied = mavlink.MAVLink_command_ack_message(400, mavlink.MAV_RESULT_DENIED, 0, 0, 0, 0)
    result = protocol.ack_result(command("arm"), step, denied, 99)
    assert (result.command_id, result.accepted, result.result) == (7, False, "MAV_RESULT_DENIED")
    assert "refused" in result.message
    ok = mavlink.MAVLink_command_ack_message(400, mavlink.MAV_RESULT_ACCEPTED, 0, 0, 0, 0)
    assert protocol.ack_result(command("arm"), step, ok, 99).accepted
    progress = mavlink.MAVLink_command_ack_message(400, mavlink.MAV_RESULT_IN_PROGRESS, 0, 0, 0, 0)
    other = mavlink.MAVLink_command_ack_message(22, mavlink.MAV_RESULT_ACCEPTED, 0, 0, 0, 0)
    assert protocol.is_final_ack(step, ok)
    assert not protocol.is_final_ack(step, progress) and not protocol.is_final_ack(step, other)


def test_position_is_dead_reckoned_to_now_within_a_bound():
    tracker = StateTracker()
    tracker.update(mavlink.MAVLink_local_position_ned_message(0, 0, 0, -1.0, 1.0, 0, 0), 10.0)
    assert np.allclose(tracker.predicted_position(10.05), (0.0, 0.05, 1.0))  # 1 m/s north
    assert np.allclose(tracker.predicted_position(15.0), (0.0, 0.2, 1.0))  # capped at 0.2 s
