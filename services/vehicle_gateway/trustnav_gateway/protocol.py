"""Pure MAVLink <-> contract mapping: telemetry -> VehicleState, VehicleCommand -> COMMAND_LONGs,
COMMAND_ACK -> CommandResult. ArduPilot Copter semantics; no I/O here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from pymavlink.mavutil import mode_mapping_acm

from trustnav_gateway import frames
from trustnav_schemas.geometry import Pose
from trustnav_schemas.messages import CommandResult, LinkHealth, VehicleCommand, VehicleState

#: ArduPilot Copter custom modes by name (STABILIZE 0, GUIDED 4, LOITER 5, RTL 6, LAND 9, BRAKE 17…).
COPTER_MODES: dict[str, int] = {name: number for number, name in mode_mapping_acm.items()}


def mode_name(custom_mode: int) -> str:
    """Copter mode name of a HEARTBEAT custom_mode (e.g. 4 -> 'GUIDED'); unknown -> 'MODE_<n>'."""
    return mode_mapping_acm.get(custom_mode, f"MODE_{custom_mode}")


def result_name(result: int) -> str:
    """MAV_RESULT enum name of a COMMAND_ACK result (e.g. 0 -> 'MAV_RESULT_ACCEPTED')."""
    entry = mavlink.enums["MAV_RESULT"].get(result)
    return entry.name if entry is not None else f"MAV_RESULT_{result}"


class StateTracker:
    """Folds the autopilot's telemetry into the stack's state (world ENU, body FLU).

    update() takes LOCAL_POSITION_NED, ATTITUDE, SYS_STATUS, EXTENDED_SYS_STATE and the vehicle's
    HEARTBEAT; other messages are ignored. Not thread-safe: call from one thread or under a lock.
    """

    def __init__(self) -> None:
        self.position = np.zeros(3)
        self.velocity = np.zeros(3)
        self.orientation: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
        self.angular_velocity = np.zeros(3)
        self.has_position = False
        self.position_time_s = 0.0
        self.has_attitude = False
        self.mode = "UNKNOWN"
        self.armed = False
        self.landed_state: int | None = None
        self.battery_voltage_v: float | None = None
        self.battery_remaining: float | None = None

    def update(self, message: mavlink.MAVLink_message, received_s: float = 0.0) -> None:
        """Fold in one message; received_s [s, monotonic] dates the position for predicted_position."""
        kind = message.get_type()
        if kind == "LOCAL_POSITION_NED":
            values = (message.x, message.y, message.z, message.vx, message.vy, message.vz)
            if all(math.isfinite(v) for v in values):
                self.position = frames.ned_to_enu(values[:3])
                self.velocity = frames.ned_to_enu(values[3:])
                self.has_position = True
                self.position_time_s = received_s
        elif kind == "ATTITUDE":
            angles = (message.roll, message.pitch, message.yaw)
            rates = (message.rollspeed, message.pitchspeed, message.yawspeed)
            if all(math.isfinite(v) for v in angles + rates):
                self.orientation = frames.attitude_ned_to_quaternion_enu(*angles)
                self.angular_velocity = frames.frd_to_flu(rates)
                self.has_attitude = True
        elif kind == "SYS_STATUS":
            # UINT16_MAX and -1 are MAVLink's "unknown".
            millivolts = message.voltage_battery
            self.battery_voltage_v = None if millivolts == 0xFFFF else millivolts / 1000.0
            remaining = message.battery_remaining
            self.battery_remaining = None if remaining < 0 else min(remaining, 100) / 100.0
        elif kind == "EXTENDED_SYS_STATE":
            self.landed_state = int(message.landed_state)
        elif kind == "HEARTBEAT":
            self.mode = mode_name(message.custom_mode)
            self.armed = bool(message.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    def predicted_position(self, now_s: float, max_age_s: float = 0.2) -> np.ndarray:
        """[m] ENU position dead-reckoned from the last LOCAL_POSITION_NED to now_s: the stopping
        point of a brake is computed from where the vehicle is, not where it was 30 ms ago."""
        age = min(max(now_s - self.position_time_s, 0.0), max_age_s)
        return self.position + self.velocity * age

    @property
    def landed(self) -> bool:
        """On the ground: from EXTENDED_SYS_STATE when the autopilot sends it, else "not armed"."""
        if self.landed_state in (None, mavlink.MAV_LANDED_STATE_UNDEFINED):
            return not self.armed
        return self.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND

    @property
    def flying(self) -> bool:
        """Armed, in the air and neither taking off nor landing: the only time setpoints are sent.

        Without EXTENDED_SYS_STATE the takeoff phase cannot be told apart; then "armed and above
        0.3 m" is used (see the README).
        """
        if not (self.armed and self.has_position):
            return False
        if self.landed_state in (None, mavlink.MAV_LANDED_STATE_UNDEFINED):
            return self.position[2] > 0.3
        return self.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR

    def vehicle_state(self, stamp_ns: int, link: LinkHealth, supervisor: str) -> VehicleState:
        return VehicleState(
            stamp_ns=stamp_ns,
            pose=Pose(
                position=tuple(float(c) for c in self.position), orientation=self.orientation
            ),
            velocity=tuple(float(c) for c in self.velocity),
            angular_velocity=tuple(float(c) for c in self.angular_velocity),
            mode=self.mode,
            armed=self.armed,
            landed=self.landed,
            link=link,
            battery_voltage_v=self.battery_voltage_v,
            battery_remaining=self.battery_remaining,
            supervisor=supervisor,
        )


@dataclass(frozen=True)
class CommandStep:
    """One COMMAND_LONG of a command and what it does, in words."""

    message: mavlink.MAVLink_command_long_message
    description: str

    @property
    def command(self) -> int:
        return int(self.message.command)


def _command_long(
    target: tuple[int, int], command: int, *params: float
) -> mavlink.MAVLink_command_long_message:
    values = [float(p) for p in params] + [0.0] * (7 - len(params))
    return mavlink.MAVLink_command_long_message(target[0], target[1], command, 0, *values)


def set_mode_step(mode: str, target: tuple[int, int]) -> CommandStep:
    """MAV_CMD_DO_SET_MODE with a Copter custom mode (acknowledged, unlike the SET_MODE message)."""
    return CommandStep(
        _command_long(
            target,
            mavlink.MAV_CMD_DO_SET_MODE,
            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            COPTER_MODES[mode],
        ),
        f"set mode {mode}",
    )


class CommandRefused(ValueError):
    """The gateway itself refuses a command (unknown mode, link down…); the message says why."""


def command_steps(
    command: VehicleCommand, mode: str, armed: bool, target: tuple[int, int]
) -> list[CommandStep]:
    """The COMMAND_LONGs that carry out ``command`` from the current mode and arming state.

    takeoff = GUIDED (if not already), arm (if not armed), MAV_CMD_NAV_TAKEOFF to altitude_m, as a
    MAVProxy user types `mode guided; arm throttle; takeoff ALT`. hold = GUIDED if not already
    (the hold itself is the supervisor's position setpoint, see the README).
    """
    action = command.action
    if action in ("arm", "disarm"):
        arm = 1 if action == "arm" else 0
        return [
            CommandStep(_command_long(target, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, arm), action)
        ]
    if action == "land":
        return [CommandStep(_command_long(target, mavlink.MAV_CMD_NAV_LAND), "land")]
    if action == "set_mode":
        name = (command.mode or "").upper()
        if name not in COPTER_MODES:
            raise CommandRefused(
                f"unknown Copter mode {command.mode!r}; known: {', '.join(sorted(COPTER_MODES))}"
            )
        return [set_mode_step(name, target)]
    steps = [] if mode == "GUIDED" else [set_mode_step("GUIDED", target)]
    if action == "hold":
        return steps
    if not armed:
        steps.append(
            CommandStep(_command_long(target, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1), "arm")
        )
    takeoff = _command_long(
        target, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, command.altitude_m
    )
    steps.append(CommandStep(takeoff, f"take off to {command.altitude_m:g} m"))
    return steps


def ack_result(
    command: VehicleCommand, step: CommandStep, ack: mavlink.MAVLink_message, stamp_ns: int
) -> CommandResult:
    """The CommandResult of one step's COMMAND_ACK."""
    name = result_name(ack.result)
    accepted = ack.result == mavlink.MAV_RESULT_ACCEPTED
    return CommandResult(
        stamp_ns=stamp_ns,
        command_id=command.command_id,
        accepted=accepted,
        result=name,
        message=f"{step.description}: {'done' if accepted else 'refused by the autopilot'}",
    )


def is_final_ack(step: CommandStep, message: mavlink.MAVLink_message) -> bool:
    """A COMMAND_ACK that answers ``step`` (IN_PROGRESS is not final: the answer comes later)."""
    return (
        message.get_type() == "COMMAND_ACK"
        and message.command == step.command
        and message.result != mavlink.MAV_RESULT_IN_PROGRESS
    )
