"""The vehicle gateway service: MAVLink link + supervisor + bus, in one control loop.

Reads vehicle/command (topic and queryable), planner/trajectory and mapping/esdf (latest only, for
the occupied-voxel check); publishes vehicle/state, vehicle/safety and vehicle/command_result. The
supervisor runs only on the control loop's thread.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from collections import deque
from collections.abc import Callable

from pydantic import Field, field_validator, model_validator
from pydantic_settings import SettingsConfigDict

from trustnav_bus import Node, ServiceSettings
from trustnav_gateway import protocol
from trustnav_gateway.control import Controller, vehicle_snapshot
from trustnav_gateway.link import DEFAULT_STREAM_RATES_HZ, LinkConfig, MavlinkLink, parse_connection
from trustnav_gateway.supervisor import SupervisorConfig, VehicleSnapshot
from trustnav_schemas import codec, keys
from trustnav_schemas.messages import CommandResult, LinkHealth, Trajectory, VehicleCommand

logger = logging.getLogger(__name__)

#: The gateway's default stream set: the issue's four plus EXTENDED_SYS_STATE, which tells a
#: takeoff or landing apart from flight (setpoints are only streamed in flight).
GATEWAY_STREAM_RATES_HZ = {**DEFAULT_STREAM_RATES_HZ, "EXTENDED_SYS_STATE": 2.0}


class GatewaySettings(ServiceSettings):
    """Settings of `trustnav service vehicle_gateway` (env TRUSTNAV_GATEWAY_<FIELD>)."""

    model_config = SettingsConfigDict(
        env_prefix="TRUSTNAV_GATEWAY_", extra="forbid", env_nested_delimiter="__"
    )

    mavlink: str = Field(
        default="udpin:127.0.0.1:14550",
        description="MAVLink connection: udpin:/udpout:/tcp:HOST:PORT or a serial device[:BAUD]",
    )
    baud: int = Field(default=115200, gt=0, description="serial baud rate when not in the string")
    source_system: int = Field(default=1, ge=1, le=255, description="our MAVLink system id")
    source_component: int = Field(default=191, ge=0, le=255, description="191 = onboard computer")
    target_system: int = Field(default=1, ge=1, le=255, description="the autopilot's system id")
    target_component: int = Field(default=1, ge=0, le=255, description="the autopilot's component")
    heartbeat_timeout_s: float = Field(
        default=3.0, gt=1.0, le=60, description="[s] link lost after"
    )
    stream_rates_hz: dict[str, float] = Field(
        default_factory=lambda: dict(GATEWAY_STREAM_RATES_HZ),
        description="MAVLink message -> rate [Hz] requested with MAV_CMD_SET_MESSAGE_INTERVAL",
    )
    setpoint_rate_hz: float = Field(default=20.0, gt=1, le=100, description="[Hz] control loop")
    yaw_along_path: bool = Field(
        default=True,
        description="heading follows the path (type_mask 0x0800) or is left alone (0x0C00)",
    )
    command_timeout_s: float = Field(default=3.0, gt=0, le=30, description="[s] per COMMAND_ACK")
    supervisor: SupervisorConfig = Field(default_factory=SupervisorConfig)

    @field_validator("mavlink")
    @classmethod
    def _check_mavlink(cls, value: str) -> str:
        parse_connection(value)
        return value

    @model_validator(mode="after")
    def _check_link(self) -> GatewaySettings:
        self.link_config()  # stream names, ids and timeouts, checked once here
        return self

    def link_config(self) -> LinkConfig:
        return LinkConfig(
            connection=self.mavlink,
            baud=self.baud,
            source_system=self.source_system,
            source_component=self.source_component,
            target_system=self.target_system,
            target_component=self.target_component,
            heartbeat_timeout_s=self.heartbeat_timeout_s,
            stream_rates_hz=dict(self.stream_rates_hz),
        )


class Gateway:
    """One vehicle's gateway on an open Node. run() is the control loop; commands may arrive on
    any thread and are executed one at a time."""

    def __init__(self, settings: GatewaySettings, node: Node) -> None:
        if len(node.namespaces) != 1:
            raise ValueError(
                f"the gateway serves one vehicle: give exactly one namespace, got {node.namespaces}"
            )
        self.settings = settings
        self.node = node
        self.namespace = node.namespaces[0]
        self.target = (settings.target_system, settings.target_component)
        self.tracker = protocol.StateTracker()
        self.controller = Controller(settings.supervisor, settings.yaw_along_path, self.target)
        self.supervisor = self.controller.supervisor
        self._lock = threading.Lock()  # tracker, acks, statustext
        self._ack_arrived = threading.Condition(self._lock)
        self._acks: deque = deque(maxlen=32)
        self._statustext: deque[tuple[float, str]] = deque(maxlen=16)
        self._command_lock = threading.Lock()
        self._plans: deque[bytes] = deque(maxlen=4)
        self._requests: queue.SimpleQueue[Callable[[int], None]] = queue.SimpleQueue()
        self.status = "starting"
        self.link = MavlinkLink(settings.link_config(), self._on_mavlink, self._on_link_event)

        self.trajectory_key = keys.PLANNER_TRAJECTORY.at(self.namespace)
        self.command_key = keys.VEHICLE_COMMAND.at(self.namespace)
        # Latest only: the control loop takes the newest map each cycle (decode errors and stale
        # stamps are counted by the bus); the supervisor checks plans against it.
        self.maps = node.subscribe_latest(keys.MAPPING_ESDF.at(self.namespace))
        self.state_out = node.publisher(keys.VEHICLE_STATE.at(self.namespace))
        self.safety_out = node.publisher(keys.VEHICLE_SAFETY.at(self.namespace))
        self.result_out = node.publisher(keys.VEHICLE_COMMAND_RESULT.at(self.namespace))
        # Raw subscriber: a trajectory that fails to decode (NaN waypoints, garbage) is itself a
        # plan to refuse with its reason, which the node's decode-and-drop path would hide.
        self._trajectory_sub = node.session.declare_subscriber(
            self.trajectory_key.expr, self._on_trajectory_sample
        )
        node.subscribe(self.command_key, self.execute)
        node.queryable(self.command_key, self.execute)
        node.stats.note("mavlink", settings.mavlink)

    # -- link side (I/O thread) ------------------------------------------------------------

    def _on_mavlink(self, message) -> None:
        kind = message.get_type()
        if message.get_srcSystem() != self.target[0]:
            return
        with self._lock:
            if kind == "COMMAND_ACK":
                # Only ACKs addressed to us (or to everyone): a GCS on the same router gets its own.
                if message.target_system in (0, self.settings.source_system) and (
                    message.target_component in (0, self.settings.source_component)
                ):
                    self._acks.append(message)
                    self._ack_arrived.notify_all()
            elif kind == "STATUSTEXT":
                self._statustext.append((time.monotonic(), message.text))
                logger.info("vehicle says: %s", message.text)
            elif message.get_srcComponent() == self.target[1]:
                self.tracker.update(message, time.monotonic())

    def _on_link_event(self, event: str) -> None:
        self.node.stats.count(f"link_{event}")
        if event == "lost":
            self.node.stats.error("vehicle link lost")

    # -- plans (zenoh callback thread) -----------------------------------------------------

    def _on_trajectory_sample(self, sample) -> None:
        # zenoh's callback thread: hand over the bytes, nothing else. A newer plan supersedes
        # what the control loop has not taken yet.
        if len(self._plans) == self._plans.maxlen:
            self.node.stats.dropped(self.trajectory_key.expr)
        self._plans.append(sample.payload.to_bytes())

    # -- commands (subscriber / queryable threads) -----------------------------------------

    def execute(self, command: VehicleCommand) -> CommandResult:
        """Carry out one command; the result is returned and published on vehicle/command_result."""
        with self._command_lock:
            logger.info(
                "command %d: %s from %s", command.command_id, command.action, command.source
            )
            result = self._execute(command)
        self.node.stats.count(f"commands_{'accepted' if result.accepted else 'refused'}")
        logger.log(
            logging.INFO if result.accepted else logging.WARNING,
            "command %d %s: %s %s",
            command.command_id,
            command.action,
            result.result,
            result.message,
        )
        self.result_out.put(result)
        return result

    def _refuse(self, command: VehicleCommand, message: str) -> CommandResult:
        return CommandResult(
            stamp_ns=time.time_ns(),
            command_id=command.command_id,
            accepted=False,
            result="REFUSED",
            message=message,
        )

    def _execute(self, command: VehicleCommand) -> CommandResult:
        if not self.link.monitor.connected:
            return self._refuse(command, "vehicle link is down (no heartbeat)")
        with self._lock:
            mode, armed, flying = self.tracker.mode, self.tracker.armed, self.tracker.flying
        if command.action == "hold" and not flying:
            return self._refuse(command, "the vehicle is not flying: nothing to hold")
        try:
            steps = protocol.command_steps(command, mode, armed, self.target)
        except protocol.CommandRefused as error:
            return self._refuse(command, str(error))
        result = CommandResult(
            stamp_ns=time.time_ns(),
            command_id=command.command_id,
            accepted=True,
            result="MAV_RESULT_ACCEPTED",
            message="nothing to send",
        )
        for step in steps:
            result = self._run_step(command, step)
            if not result.accepted:
                return result
        if command.action == "hold":
            self._requests.put(lambda now: self.supervisor.command_hold(now, "commanded"))
            return result.model_copy(update={"message": "holding at the stopping point"})
        if command.action == "takeoff" or (
            command.action == "set_mode" and (command.mode or "").upper() == "GUIDED"
        ):
            self._requests.put(lambda now: self.supervisor.release_hold())
        return result

    def _run_step(self, command: VehicleCommand, step: protocol.CommandStep) -> CommandResult:
        """Send one COMMAND_LONG and wait for its final COMMAND_ACK, resending once a second."""
        started = time.monotonic()
        deadline = started + self.settings.command_timeout_s
        confirmation = 0
        with self._lock:
            self._acks.clear()
        while time.monotonic() < deadline:
            step.message.confirmation = confirmation
            self.link.send(step.message)
            resend_at = min(deadline, time.monotonic() + 1.0)
            with self._lock:
                while True:
                    ack = next((a for a in self._acks if protocol.is_final_ack(step, a)), None)
                    remaining = resend_at - time.monotonic()
                    if ack is not None or remaining <= 0:
                        break
                    self._ack_arrived.wait(remaining)
                said = [text for t, text in self._statustext if t >= started]
            if ack is not None:
                result = protocol.ack_result(command, step, ack, time.time_ns())
                if said and not result.accepted:
                    result = result.model_copy(
                        update={"message": f"{result.message} ({'; '.join(said)})"}
                    )
                return result
            confirmation = min(confirmation + 1, 255)
        return CommandResult(
            stamp_ns=time.time_ns(),
            command_id=command.command_id,
            accepted=False,
            result="TIMEOUT",
            message=f"{step.description}: no COMMAND_ACK within {self.settings.command_timeout_s} s",
        )

    # -- control loop (main thread) --------------------------------------------------------

    def _snapshot(self) -> VehicleSnapshot:
        with self._lock:
            return vehicle_snapshot(self.tracker, self.link.monitor.connected, time.monotonic())

    def _take_plans(self, now_ns: int, vehicle: VehicleSnapshot) -> None:
        while self._plans:
            payload = self._plans.popleft()
            try:
                trajectory = codec.decode(payload, Trajectory)
            except codec.DecodeError as error:
                self.node.stats.decode_error(self.trajectory_key.expr, str(error))
                self.supervisor.reject(f"undecodable trajectory: {error}", now_ns)
                continue
            self.node.stats.message(self.trajectory_key.expr, "in")
            self.controller.offer_trajectory(trajectory, now_ns, vehicle)

    def _link_health(self) -> LinkHealth:
        counters = self.link.counters
        age = self.link.monitor.age(time.monotonic())
        return LinkHealth(
            connected=self.link.monitor.connected,
            heartbeat_age_s=age if math.isfinite(age) else 1e9,
            messages_received=counters.received,
            messages_dropped=counters.malformed + counters.sequence_lost,
        )

    def cycle(self) -> None:
        """One control cycle: inputs, supervisor decision, setpoint, events, state."""
        now_ns = time.time_ns()
        while not self._requests.empty():
            self._requests.get()(now_ns)
        vehicle = self._snapshot()
        esdf = self.maps.get(timeout=0)
        if esdf is not None:
            try:
                self.controller.offer_map(esdf, now_ns, vehicle)
            except ValueError as error:  # decoded but unusable (the contract should prevent it)
                self.node.report_error(keys.MAPPING_ESDF.stream, str(error))
        self._take_plans(now_ns, vehicle)
        decision, setpoint = self.controller.decide(now_ns, vehicle, self.link.time_boot_ms())
        if setpoint is not None:
            self.link.send(setpoint)
        for event in self.supervisor.drain_events():
            self.safety_out.put(event)
        if decision.status != self.status:
            logger.info("supervisor: %s", decision.status)
            self.status = decision.status
        with self._lock:
            # No pose is published before the autopilot has reported one: a made-up origin would
            # be planned from and recorded as flown.
            state = (
                self.tracker.vehicle_state(now_ns, self._link_health(), decision.status)
                if self.tracker.has_position
                else None
            )
        if state is not None:
            self.state_out.put(state)
        self._report()

    def _report(self) -> None:
        stats = self.node.stats
        for name, value in self.supervisor.counters.items():
            stats.count(name, value - stats.counter(name))
        for name, value in vars(self.link.counters).items():
            stats.count(f"mavlink_{name}", value - stats.counter(f"mavlink_{name}"))
        stats.note("supervisor", self.status)
        # No map (or an old one): plans fly unchecked against obstacles, which is a degradation.
        stats.note("occupancy", self.supervisor.occupancy)
        stats.set_state(None if self.supervisor.occupancy == "on" else "degraded")
        stats.note("mode", self.tracker.mode)
        stats.note("link", "up" if self.link.monitor.connected else "down")

    def run(self) -> None:
        """Start the link and run the control loop until the node stops."""
        period = 1.0 / self.settings.setpoint_rate_hz
        self.link.start()
        try:
            next_cycle = time.monotonic()
            while self.node.running:
                self.cycle()
                next_cycle += period
                delay = next_cycle - time.monotonic()
                if delay < -period:
                    next_cycle = time.monotonic()  # fell behind: do not burst to catch up
                    self.node.stats.count("control_overruns")
                self.node.wait(max(0.0, delay))
        finally:
            self.close()

    def close(self) -> None:
        self.link.close()
        self._trajectory_sub.undeclare()


def run(settings: GatewaySettings) -> None:
    """Open the node and fly until SIGINT/SIGTERM."""
    with Node("vehicle_gateway", settings.bus) as node:
        Gateway(settings, node).run()
