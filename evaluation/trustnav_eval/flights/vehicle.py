"""The simulated Copter behind the gateway's MAVLink handling, in simulated time.

Every message crosses as MAVLink 2 bytes, packed by the sender's and parsed by the receiver's
pymavlink instance, exactly as on the demo's UDP link (float32 fields, ids, target checks); only
the socket and the wall clock are gone. The vehicle side is `trustnav_sim.mavlink_vehicle.SimCopter`
(what `trustnav service sim_vehicle` runs); the gateway side is the gateway's own StateTracker,
HeartbeatMonitor, stream requests and command steps.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")  # must precede the pymavlink import: MAVLink 2 framing

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from trustnav_gateway import protocol
from trustnav_gateway.link import HeartbeatMonitor, message_interval_command
from trustnav_gateway.service import GATEWAY_STREAM_RATES_HZ, GatewaySettings
from trustnav_schemas.messages import LinkHealth, VehicleCommand
from trustnav_sim.mavlink_vehicle import SimCopter, SimVehicleConfig


class CommandFailed(RuntimeError):
    """The simulated autopilot refused or did not answer a command."""


class SimulatedVehicle:
    """A SimCopter and the gateway's view of it, joined by an in-memory MAVLink link.

    ``step(dt)`` advances physics by dt [s] and folds the telemetry due into ``tracker``;
    ``send(message)`` delivers a gateway message to the autopilot."""

    def __init__(self, config: SimVehicleConfig, gateway: GatewaySettings | None = None) -> None:
        gateway = gateway or GatewaySettings()
        self.copter = SimCopter(config)
        self.target = (gateway.target_system, gateway.target_component)
        self._gateway_side = mavlink.MAVLink(
            None, srcSystem=gateway.source_system, srcComponent=gateway.source_component
        )
        self._vehicle_side = mavlink.MAVLink(
            None, srcSystem=config.system_id, srcComponent=config.component_id
        )
        self._gateway_parser = mavlink.MAVLink(None)
        self._vehicle_parser = mavlink.MAVLink(None)
        self.tracker = protocol.StateTracker()
        self.monitor = HeartbeatMonitor(gateway.heartbeat_timeout_s)
        self.acks: list[mavlink.MAVLink_message] = []
        self.received = 0
        self._streams_requested = False
        self._stream_rates = dict(gateway.stream_rates_hz or GATEWAY_STREAM_RATES_HZ)

    @property
    def time_s(self) -> float:
        return self.copter.time_s

    def time_boot_ms(self) -> int:
        return int(self.copter.time_s * 1000) & 0xFFFFFFFF

    def send(self, message: mavlink.MAVLink_message) -> None:
        """One gateway -> autopilot message, through MAVLink bytes."""
        for parsed in self._vehicle_parser.parse_buffer(message.pack(self._gateway_side)) or []:
            self.copter.handle(parsed)

    def step(self, dt_s: float) -> None:
        """Physics for dt_s, then the telemetry due, as the gateway's link thread would take it."""
        self.copter.step(dt_s)
        now = self.copter.time_s
        for message in self.copter.telemetry():
            for parsed in self._gateway_parser.parse_buffer(message.pack(self._vehicle_side)) or []:
                self._receive(parsed, now)
        self.monitor.update(now)

    def _receive(self, message: mavlink.MAVLink_message, now_s: float) -> None:
        """What the gateway's link and _on_mavlink do with one message from the autopilot."""
        if message.get_srcSystem() != self.target[0]:
            return
        self.received += 1
        kind = message.get_type()
        if kind == "HEARTBEAT" and message.get_srcComponent() == self.target[1]:
            event = self.monitor.heartbeat(now_s)
            if event is not None and not self._streams_requested:
                # The link asks for its streams each time it comes up (link.py).
                self._streams_requested = True
                for name, rate in self._stream_rates.items():
                    self.send(message_interval_command(name, rate, *self.target))
        if kind == "COMMAND_ACK":
            self.acks.append(message)
        elif kind != "STATUSTEXT" and message.get_srcComponent() == self.target[1]:
            self.tracker.update(message, now_s)

    def link_health(self) -> LinkHealth:
        age = self.monitor.age(self.copter.time_s)
        return LinkHealth(
            connected=self.monitor.connected,
            heartbeat_age_s=age if age != float("inf") else 1e9,
            messages_received=self.received,
            messages_dropped=0,
        )

    def command(self, command: VehicleCommand, dt_s: float, timeout_s: float = 3.0) -> None:
        """Carry out an operator's command as the gateway does (its COMMAND_LONG steps, each
        waiting for its final COMMAND_ACK), stepping the simulation while it waits."""
        steps = protocol.command_steps(command, self.tracker.mode, self.tracker.armed, self.target)
        for step in steps:
            self.acks.clear()
            self.send(step.message)
            waited = 0.0
            while True:
                ack = next((a for a in self.acks if protocol.is_final_ack(step, a)), None)
                if ack is not None:
                    break
                if waited >= timeout_s:
                    raise CommandFailed(f"{step.description}: no COMMAND_ACK in {timeout_s} s")
                self.step(dt_s)
                waited += dt_s
            if ack.result != mavlink.MAV_RESULT_ACCEPTED:
                raise CommandFailed(
                    f"{step.description}: {protocol.result_name(ack.result)} "
                    f"({'; '.join(self.copter_messages()) or 'no reason given'})"
                )

    def copter_messages(self) -> list[str]:
        return [str(m.text) for m in self.copter.outbox if m.get_type() == "STATUSTEXT"]

    def wait_connected(self, dt_s: float, timeout_s: float = 5.0) -> None:
        waited = 0.0
        while not (self.monitor.connected and self.tracker.has_position):
            if waited >= timeout_s:
                raise CommandFailed(f"no heartbeat and position within {timeout_s} s")
            self.step(dt_s)
            waited += dt_s
