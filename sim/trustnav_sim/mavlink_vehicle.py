"""A simulated ArduPilot Copter that speaks the MAVLink subset the gateway uses, flown by the quadrotor model.

Not ArduPilot SITL: it implements HEARTBEAT, COMMAND_LONG (arm/disarm, takeoff, land, mode, message
intervals), SET_MODE, SET_POSITION_TARGET_LOCAL_NED and the telemetry the gateway reads, with
Copter's modes, arming checks and guided timeout, so the whole stack can fly on one machine.
"""

from __future__ import annotations

import logging
import math
import os
import threading
import time
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

os.environ.setdefault("MAVLINK20", "1")  # must precede the pymavlink import: MAVLink 2 framing

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from trustnav_sim.quadrotor import (
    Quadrotor,
    QuadrotorParams,
    QuadrotorState,
    TrackingTarget,
    matrix_to_roll_pitch_yaw,
    quaternion_to_matrix,
    roll_pitch_yaw_to_quaternion,
)

logger = logging.getLogger(__name__)

STABILIZE, GUIDED, LOITER, RTL, LAND, BRAKE = 0, 4, 5, 6, 9, 17
MODE_NAMES = {
    STABILIZE: "STABILIZE",
    GUIDED: "GUIDED",
    LOITER: "LOITER",
    RTL: "RTL",
    LAND: "LAND",
    BRAKE: "BRAKE",
}
#: Modes Copter lets you arm in (LAND, RTL and BRAKE refuse, as in ArduPilot).
ARMABLE_MODES = frozenset({STABILIZE, GUIDED, LOITER})
FORCE_DISARM_MAGIC = 21196.0

# NED <-> ENU is a swap of x/y and a flip of z; FRD <-> FLU a flip of y and z. Both are involutions.
_NED_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
_FRD_FLU = np.diag([1.0, -1.0, -1.0])

#: Messages the vehicle can stream, with their default rates [Hz] before any SET_MESSAGE_INTERVAL.
STREAMABLE = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 4.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: 4.0,
}


def enu_to_ned(v: np.ndarray) -> np.ndarray:
    """(e, n, u) -> (n, e, -u); the same map takes NED back to ENU."""
    return _NED_ENU @ np.asarray(v, dtype=float)


@dataclass(frozen=True)
class SimVehicleConfig:
    """The simulated Copter: identity, start pose (world ENU = the autopilot's local frame rotated),
    and the behaviour constants ArduPilot has as parameters (named after them where it has one)."""

    system_id: int = 1
    component_id: int = 1
    start_position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    start_yaw_rad: float = 0.0  # ENU yaw; 0 = facing east
    guided_timeout_s: float = 3.0  # GUID_TIMEOUT
    land_speed_mps: float = 0.5  # LAND_SPEED
    rtl_altitude_m: float = 2.0  # RTL_ALT (indoors)
    takeoff_done_margin_m: float = 0.05
    endurance_s: float = 900.0  # battery from full to empty while armed
    low_battery_arm_limit: float = 0.15
    params: QuadrotorParams = field(default_factory=QuadrotorParams)

    def __post_init__(self) -> None:
        for name in ("system_id", "component_id"):
            if not 1 <= getattr(self, name) <= 255:
                raise ValueError(f"SimVehicleConfig.{name} must be 1..255")
        for name in ("guided_timeout_s", "land_speed_mps", "rtl_altitude_m", "endurance_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"SimVehicleConfig.{name} must be finite and > 0, got {value!r}")
        if len(self.start_position) != 3 or not all(map(math.isfinite, self.start_position)):
            raise ValueError("SimVehicleConfig.start_position must be a finite (x, y, z)")


def target_from_setpoint(message: mavlink.MAVLink_message) -> TrackingTarget | None:
    """SET_POSITION_TARGET_LOCAL_NED -> TrackingTarget (world ENU), honouring type_mask as Copter
    does: a group (position, velocity, acceleration) is used only when none of its bits is set.
    None when the message cannot be used (force bit, NaN in a used field)."""
    mask = message.type_mask
    if mask & 0x0200:  # FORCE_SET: Copter does not accept forces
        return None
    parts: dict[str, object] = {}
    for name, bits, values in (
        ("position", 0x0007, (message.x, message.y, message.z)),
        ("velocity", 0x0038, (message.vx, message.vy, message.vz)),
        ("acceleration", 0x01C0, (message.afx, message.afy, message.afz)),
    ):
        if mask & bits == 0:
            if not all(math.isfinite(v) for v in values):
                return None
            parts[name] = enu_to_ned(values)
    if not mask & 0x0400:
        if not math.isfinite(message.yaw):
            return None
        parts["yaw"] = _wrap(math.pi / 2 - message.yaw)
    elif not mask & 0x0800:
        if not math.isfinite(message.yaw_rate):
            return None
        parts["yaw_rate"] = -message.yaw_rate
    return TrackingTarget(**parts)


@dataclass
class _Setpoint:
    target: TrackingTarget
    received_s: float


class SimCopter:
    """The vehicle without I/O: handle() messages, step() physics, telemetry() due messages.

    Times are simulation seconds since boot. ``counters`` counts what was received, refused and
    ignored; ``statustext`` collects the messages Copter would print (sent as STATUSTEXT).
    """

    def __init__(self, config: SimVehicleConfig | None = None) -> None:
        self.config = config or SimVehicleConfig()
        start = QuadrotorState(
            position=np.array(self.config.start_position, dtype=float),
            orientation=roll_pitch_yaw_to_quaternion(0.0, 0.0, self.config.start_yaw_rad),
        )
        self.quad = Quadrotor(self.config.params, start)
        self.state = self.quad.state
        self.mode = STABILIZE
        self.armed = False
        self.home = self.state.position.copy()
        self.time_s = 0.0
        self.armed_time_s = 0.0
        self.counters: Counter = Counter()
        self.outbox: list[mavlink.MAVLink_message] = []
        self._takeoff_altitude: float | None = None
        self._setpoint: _Setpoint | None = None
        self._hold: np.ndarray | None = None  # position held by LOITER/BRAKE/GUIDED without targets
        self._rtl_phase = "climb"
        self._intervals = {mid: 1.0 / rate for mid, rate in STREAMABLE.items()}
        self._next_send = dict.fromkeys(self._intervals, 0.0)

    # -- state -----------------------------------------------------------------------------

    @property
    def battery_remaining(self) -> float:
        return max(0.0, 1.0 - self.armed_time_s / self.config.endurance_s)

    @property
    def on_ground(self) -> bool:
        return self.state.on_ground or self.state.position[2] <= self.config.params.floor_z_m + 0.02

    @property
    def landed_state(self) -> int:
        if self._takeoff_altitude is not None:
            return mavlink.MAV_LANDED_STATE_TAKEOFF
        if self.on_ground:
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if self.mode == LAND or (self.mode == RTL and self._rtl_phase == "land"):
            return mavlink.MAV_LANDED_STATE_LANDING
        return mavlink.MAV_LANDED_STATE_IN_AIR

    def _say(self, severity: int, text: str) -> None:
        logger.info("sim vehicle: %s", text)
        self.outbox.append(mavlink.MAVLink_statustext_message(severity, text.encode()[:50]))

    def _ack(self, command: int, result: int, request: mavlink.MAVLink_message) -> None:
        self.counters[f"ack_{mavlink.enums['MAV_RESULT'][result].name}"] += 1
        self.outbox.append(
            mavlink.MAVLink_command_ack_message(
                command, result, 0, 0, request.get_srcSystem(), request.get_srcComponent()
            )
        )

    # -- messages in -----------------------------------------------------------------------

    def handle(self, message: mavlink.MAVLink_message) -> None:
        """React to one received message; replies go to ``outbox``."""
        kind = message.get_type()
        self.counters["received"] += 1
        if kind == "BAD_DATA":
            self.counters["malformed"] += 1
            return
        if kind == "COMMAND_LONG" and self._for_me(message):
            self._command(message)
        elif kind == "SET_MODE" and message.target_system in (0, self.config.system_id):
            result = self._set_mode(int(message.custom_mode))
            self._ack(mavlink.MAVLINK_MSG_ID_SET_MODE, result, message)
        elif kind == "SET_POSITION_TARGET_LOCAL_NED" and self._for_me(message):
            self._position_target(message)
        elif kind == "HEARTBEAT":
            self.counters["heartbeats_received"] += 1
        else:
            # What a real autopilot also does with messages it does not handle: nothing.
            self.counters["ignored"] += 1

    def _for_me(self, message: mavlink.MAVLink_message) -> bool:
        return message.target_system in (0, self.config.system_id) and message.target_component in (
            0,
            self.config.component_id,
        )

    def _command(self, m: mavlink.MAVLink_message) -> None:
        command = m.command
        if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            result = (
                self._arm() if m.param1 == 1.0 else self._disarm(m.param2 == FORCE_DISARM_MAGIC)
            )
        elif command == mavlink.MAV_CMD_NAV_TAKEOFF:
            result = self._takeoff(m.param7)
        elif command == mavlink.MAV_CMD_NAV_LAND:
            result = self._set_mode(LAND)
        elif command == mavlink.MAV_CMD_DO_SET_MODE:
            if not int(m.param1) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                result = mavlink.MAV_RESULT_UNSUPPORTED
            else:
                result = self._set_mode(int(m.param2))
        elif command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._set_interval(int(m.param1), m.param2)
        elif command == mavlink.MAV_CMD_REQUEST_MESSAGE:
            result = self._request_message(int(m.param1))
        else:
            self.counters["unsupported_commands"] += 1
            result = mavlink.MAV_RESULT_UNSUPPORTED
        self._ack(command, result, m)

    def _arm(self) -> int:
        if self.armed:
            return mavlink.MAV_RESULT_ACCEPTED
        if self.mode not in ARMABLE_MODES:
            self._say(
                mavlink.MAV_SEVERITY_CRITICAL, f"Arm: Mode not armable ({MODE_NAMES[self.mode]})"
            )
            return mavlink.MAV_RESULT_FAILED
        if not self.on_ground:
            self._say(mavlink.MAV_SEVERITY_CRITICAL, "Arm: not landed")
            return mavlink.MAV_RESULT_FAILED
        if self.battery_remaining < self.config.low_battery_arm_limit:
            self._say(mavlink.MAV_SEVERITY_CRITICAL, "PreArm: Battery low")
            return mavlink.MAV_RESULT_FAILED
        self.armed = True
        self._say(mavlink.MAV_SEVERITY_INFO, "Arming motors")
        return mavlink.MAV_RESULT_ACCEPTED

    def _disarm(self, forced: bool) -> int:
        if not self.armed:
            return mavlink.MAV_RESULT_ACCEPTED
        if not self.on_ground and not forced:
            self._say(mavlink.MAV_SEVERITY_CRITICAL, "Disarm: not landed (use force)")
            return mavlink.MAV_RESULT_FAILED
        self._disarm_now("Disarming motors")
        return mavlink.MAV_RESULT_ACCEPTED

    def _disarm_now(self, text: str) -> None:
        self.armed = False
        self._takeoff_altitude = None
        self._setpoint = None
        self._say(mavlink.MAV_SEVERITY_INFO, text)

    def _takeoff(self, altitude_m: float) -> int:
        if self.mode != GUIDED or not self.armed or not self.on_ground:
            self._say(mavlink.MAV_SEVERITY_WARNING, "Takeoff: needs GUIDED, armed and landed")
            return mavlink.MAV_RESULT_FAILED
        if not (math.isfinite(altitude_m) and 0.0 < altitude_m <= 100.0):
            return mavlink.MAV_RESULT_DENIED
        self._takeoff_altitude = self.home[2] + float(altitude_m)
        self._setpoint = None
        self._hold = np.array([*self.state.position[:2], self._takeoff_altitude])
        return mavlink.MAV_RESULT_ACCEPTED

    def _set_mode(self, mode: int) -> int:
        if mode not in MODE_NAMES:
            self.counters["unsupported_modes"] += 1
            return mavlink.MAV_RESULT_FAILED
        if mode != self.mode:
            self.mode = mode
            self._takeoff_altitude = None
            self._setpoint = None
            self._rtl_phase = "climb"
            self._hold = None if mode == BRAKE else self._stopping_point()
            self.counters[f"mode_{MODE_NAMES[mode]}"] += 1
        return mavlink.MAV_RESULT_ACCEPTED

    def _set_interval(self, message_id: int, interval_us: float) -> int:
        if message_id not in STREAMABLE:
            return mavlink.MAV_RESULT_FAILED
        if interval_us == -1:
            self._intervals[message_id] = math.inf
        elif interval_us == 0:
            self._intervals[message_id] = 1.0 / STREAMABLE[message_id]
        elif interval_us > 0:
            self._intervals[message_id] = max(interval_us * 1e-6, 0.002)
        else:
            return mavlink.MAV_RESULT_DENIED
        self._next_send[message_id] = self.time_s
        return mavlink.MAV_RESULT_ACCEPTED

    def _request_message(self, message_id: int) -> int:
        if message_id not in STREAMABLE:
            return mavlink.MAV_RESULT_FAILED
        self.outbox.append(self._telemetry_message(message_id))
        return mavlink.MAV_RESULT_ACCEPTED

    def _position_target(self, message: mavlink.MAVLink_message) -> None:
        if message.coordinate_frame != mavlink.MAV_FRAME_LOCAL_NED:
            self.counters["setpoints_unsupported_frame"] += 1
            return
        if (
            self.mode != GUIDED
            or not self.armed
            or (self.on_ground and self._takeoff_altitude is None)
        ):
            # Copter ignores targets outside GUIDED and on the ground: takeoff comes first.
            self.counters["setpoints_ignored"] += 1
            return
        target = target_from_setpoint(message)
        if target is None:
            self.counters["setpoints_invalid"] += 1
            return
        self.counters["setpoints"] += 1
        self._takeoff_altitude = None  # as in Copter, a new target ends the takeoff
        self._setpoint = _Setpoint(target, self.time_s)

    # -- physics ---------------------------------------------------------------------------

    def _stopping_point(self) -> np.ndarray:
        v = self.state.velocity
        return self.state.position + v * np.linalg.norm(v) / (2.0 * 3.0)

    def _target(self) -> TrackingTarget | None:
        """What the flight mode asks of the controller now (None: motors idle)."""
        if not self.armed or (self.on_ground and self._takeoff_altitude is None):
            return None
        if self.mode == GUIDED:
            if self._takeoff_altitude is not None:
                return TrackingTarget(position=self._hold)
            if self._setpoint is not None:
                if self.time_s - self._setpoint.received_s <= self.config.guided_timeout_s:
                    return self._setpoint.target
                self._timeout_setpoint()
            return self._hold_target()
        if self.mode in (LOITER, BRAKE):
            if self._hold is None and np.linalg.norm(self.state.velocity) < 0.1:
                self._hold = self.state.position.copy()
            return (
                self._hold_target()
                if self._hold is not None
                else TrackingTarget(velocity=np.zeros(3))
            )
        if self.mode == LAND:
            return self._land_target()
        if self.mode == RTL:
            return self._rtl_target()
        # STABILIZE with no pilot: as if the sticks were centred at hover throttle.
        return TrackingTarget(velocity=np.zeros(3))

    def _timeout_setpoint(self) -> None:
        """Copter's guided timeout: velocity and acceleration targets are dropped; a position
        target stays, a pure velocity target becomes a stop where the vehicle is."""
        target = self._setpoint.target
        self._hold = target.position if target.position is not None else self._stopping_point()
        self._setpoint = None
        self.counters["guided_timeouts"] += 1
        self._say(mavlink.MAV_SEVERITY_WARNING, "Guided: setpoint timeout, stopping")

    def _hold_target(self) -> TrackingTarget:
        if self._hold is None:
            self._hold = self._stopping_point()
        return TrackingTarget(position=self._hold)

    def _land_target(self) -> TrackingTarget:
        if self._hold is None:
            self._hold = self.state.position.copy()
        x, y = self._hold[:2]
        return TrackingTarget(
            position=np.array([x, y, self.state.position[2]]),
            velocity=np.array([0.0, 0.0, -self.config.land_speed_mps]),
        )

    def _rtl_target(self) -> TrackingTarget:
        p = self.state.position
        altitude = max(self.home[2] + self.config.rtl_altitude_m, p[2])
        if self._rtl_phase == "climb":
            if p[2] >= self.home[2] + self.config.rtl_altitude_m - 0.1:
                self._rtl_phase = "return"
            return TrackingTarget(position=np.array([p[0], p[1], altitude]))
        if self._rtl_phase == "return":
            above_home = np.array([self.home[0], self.home[1], altitude])
            if (
                np.linalg.norm(p[:2] - self.home[:2]) < 0.2
                and np.linalg.norm(self.state.velocity) < 0.2
            ):
                self._rtl_phase = "land"
                self._hold = above_home
            return TrackingTarget(position=above_home)
        return self._land_target()

    def step(self, dt: float) -> None:
        """Advance the simulation by dt [s] at the model's fixed physics rate."""
        target = self._target()
        self.state = self.quad.step(dt, target)
        self.time_s += dt
        if self.armed:
            self.armed_time_s += dt
        if self._takeoff_altitude is not None and (
            self.state.position[2] >= self._takeoff_altitude - self.config.takeoff_done_margin_m
        ):
            self._takeoff_altitude = None
            self._say(mavlink.MAV_SEVERITY_INFO, "Takeoff complete")
        landing = self.mode == LAND or (self.mode == RTL and self._rtl_phase == "land")
        if self.armed and landing and self.on_ground:
            self._disarm_now("Land complete: disarming")

    # -- telemetry out ---------------------------------------------------------------------

    def telemetry(self) -> list[mavlink.MAVLink_message]:
        """Messages due now at their configured intervals, plus anything in the outbox."""
        due, self.outbox = self.outbox, []
        for message_id, interval in self._intervals.items():
            if self.time_s >= self._next_send[message_id]:
                due.append(self._telemetry_message(message_id))
                # Catch up without bursts after a pause.
                self._next_send[message_id] = max(
                    self._next_send[message_id] + interval, self.time_s
                )
        return due

    def _telemetry_message(self, message_id: int) -> mavlink.MAVLink_message:
        boot_ms = int(self.time_s * 1000) & 0xFFFFFFFF
        s = self.state
        if message_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            base = (
                mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
            )
            if self.mode == GUIDED:
                base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
            if self.armed:
                base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            status = mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY
            return mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_QUADROTOR,
                mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                base,
                self.mode,
                status,
                3,
            )
        if message_id == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            # The local frame's origin (ArduPilot's EKF origin) is the world origin, so the stack's
            # world frame and the simulated world coincide.
            p, v = enu_to_ned(s.position), enu_to_ned(s.velocity)
            return mavlink.MAVLink_local_position_ned_message(boot_ms, *p, *v)
        if message_id == mavlink.MAVLINK_MSG_ID_ATTITUDE:
            r_ned_frd = _NED_ENU @ quaternion_to_matrix(s.orientation) @ _FRD_FLU
            roll, pitch, yaw = matrix_to_roll_pitch_yaw(r_ned_frd)
            p, q, r = _FRD_FLU @ s.angular_velocity
            return mavlink.MAVLink_attitude_message(boot_ms, roll, pitch, yaw, p, q, r)
        if message_id == mavlink.MAVLINK_MSG_ID_SYS_STATUS:
            remaining = self.battery_remaining
            millivolts = int(1000 * (14.0 + 2.8 * remaining))  # a 4S pack, 3.5..4.2 V per cell
            current_ca = 1500 if self.armed else 50
            return mavlink.MAVLink_sys_status_message(
                0, 0, 0, 300, millivolts, current_ca, round(100 * remaining), 0, 0, 0, 0, 0, 0
            )
        return mavlink.MAVLink_extended_sys_state_message(
            mavlink.MAV_VTOL_STATE_UNDEFINED, self.landed_state
        )


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


class MavlinkVehicle:
    """SimCopter on a real MAVLink connection, in real time, on one thread.

    Physics runs at the model's fixed rate; received messages are handled between physics steps;
    malformed bytes are counted (``counters["malformed"]``) and skipped.
    """

    def __init__(self, connection: str, config: SimVehicleConfig | None = None) -> None:
        self.copter = SimCopter(config)
        self.connection = connection
        cfg = self.copter.config
        self._conn = mavutil.mavlink_connection(
            connection,
            source_system=cfg.system_id,
            source_component=cfg.component_id,
            dialect="ardupilotmega",
            robust_parsing=True,
        )
        self._conn.first_byte = False  # pin MAVLink 2 whatever the first byte is
        self._datagrams = connection.startswith("udp")
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.lag_resets = 0

    def stop(self) -> None:
        self._stop.set()

    @property
    def counters(self) -> Counter:
        with self._lock:
            return Counter(self.copter.counters)

    def snapshot(self) -> tuple[QuadrotorState, int, bool]:
        """(true state, mode, armed) for tests and tools, taken between physics steps."""
        with self._lock:
            return self.copter.state.copy(), self.copter.mode, self.copter.armed

    def run(self, duration_s: float | None = None) -> None:
        """Serve until stop() (or duration_s of wall time)."""
        dt = 1.0 / self.copter.config.params.physics_rate_hz
        start = time.monotonic()
        sim_elapsed = 0.0
        try:
            while not self._stop.is_set():
                wall = time.monotonic() - start
                if duration_s is not None and wall >= duration_s:
                    break
                self._read_all()
                steps = 0
                with self._lock:
                    while sim_elapsed + dt <= wall and steps < 20:
                        self.copter.step(dt)
                        sim_elapsed += dt
                        steps += 1
                    if wall - sim_elapsed > 0.25:
                        # Starved of CPU: skip ahead rather than fly in slow motion for ever.
                        self.lag_resets += 1
                        sim_elapsed = wall
                    outgoing = self.copter.telemetry()
                for message in outgoing:
                    self._send(message)
                self._conn.select(max(0.0, sim_elapsed + dt - (time.monotonic() - start)))
        finally:
            self._conn.close()

    def _read_all(self) -> None:
        mav = self._conn.mav
        for _ in range(200):
            try:
                message = mav.parse_char(b"")
                if message is None:
                    if self._datagrams and mav.buf_len() > 0:
                        # A datagram never splits a frame: leftovers are noise.
                        with self._lock:
                            self.copter.counters["malformed"] += 1
                        mav.buf, mav.buf_index = bytearray(), 0
                    data = self._conn.recv(mav.bytes_needed())
                    if not data:
                        return
                    message = mav.parse_char(data)
            except Exception as error:  # pymavlink raises several types on garbage
                with self._lock:
                    self.copter.counters["malformed"] += 1
                logger.debug("malformed MAVLink: %s", error)
                mav.buf, mav.buf_index = bytearray(), 0
                continue
            if message is not None:
                with self._lock:
                    self.copter.handle(message)

    def _send(self, message: mavlink.MAVLink_message) -> None:
        try:
            self._conn.mav.send(message)
        except OSError as error:
            # Nobody listening yet (udpout before the gateway starts): keep simulating.
            self.copter.counters["send_errors"] += 1
            logger.debug("send failed: %s", error)
