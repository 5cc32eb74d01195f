"""The MAVLink link over real UDP sockets: heartbeats both ways, stream requests, noise survival."""

import socket
import threading
import time

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from trustnav_gateway.link import (
    HeartbeatMonitor,
    LinkConfig,
    MavlinkLink,
    message_interval_command,
    parse_connection,
)


def test_parse_connection_forms():
    assert parse_connection("udpin:0.0.0.0:14550").device == "udpin:0.0.0.0:14550"
    assert not parse_connection("tcp:127.0.0.1:5760").serial
    serial = parse_connection("serial:/dev/ttyUSB0:921600")
    assert (serial.device, serial.baud, serial.serial) == ("/dev/ttyUSB0", 921600, True)
    assert parse_connection("/dev/ttyACM0", 57600).baud == 57600
    for bad in ("udp://x", "udpin:host", "udpin:host:99999", "http:a:1", ""):
        with pytest.raises(ValueError, match="MAVLink connection"):
            parse_connection(bad)


def test_link_config_rejects_bad_values():
    with pytest.raises(ValueError, match="unknown MAVLink message 'NOPE'"):
        LinkConfig("udpin:127.0.0.1:1", stream_rates_hz={"NOPE": 1.0})
    with pytest.raises(ValueError, match="heartbeat_period_s"):
        LinkConfig("udpin:127.0.0.1:1", heartbeat_timeout_s=0.5, heartbeat_period_s=1.0)
    with pytest.raises(ValueError, match="target_system"):
        LinkConfig("udpin:127.0.0.1:1", target_system=0)


def test_heartbeat_monitor_up_lost_recovered():
    monitor = HeartbeatMonitor(timeout_s=2.0)
    assert monitor.update(0.0) is None and monitor.age(0.0) == float("inf")
    assert monitor.heartbeat(1.0) == "up"
    assert monitor.heartbeat(2.0) is None
    assert monitor.update(3.9) is None
    assert monitor.update(4.1) == "lost" and not monitor.connected
    assert monitor.update(5.0) is None
    assert monitor.heartbeat(6.0) == "recovered"
    assert monitor.losses == 1


def test_message_interval_command_fields():
    command = message_interval_command("ATTITUDE", 25.0, 1, 1)
    assert command.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
    assert command.param1 == mavlink.MAVLINK_MSG_ID_ATTITUDE
    assert command.param2 == pytest.approx(40000.0)


class FakeVehicle:
    """A raw pymavlink peer that sends heartbeats on demand and records what it receives."""

    def __init__(self, port: int, scheme: str = "udpout") -> None:
        self.conn = mavutil.mavlink_connection(
            f"{scheme}:127.0.0.1:{port}",
            source_system=1,
            source_component=1,
            dialect="ardupilotmega",
        )
        self.received: list = []
        self.beating = threading.Event()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def run(self) -> None:
        next_beat = 0.0
        while not self.stop.is_set():
            if self.beating.is_set() and time.monotonic() > next_beat:
                self.conn.mav.heartbeat_send(
                    mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 4, 4
                )
                next_beat = time.monotonic() + 0.1
            message = self.conn.recv_msg()
            if message is not None:
                self.received.append(message)
            else:
                time.sleep(0.01)

    def close(self) -> None:
        self.stop.set()
        self.thread.join()
        self.conn.close()


def wait_for(predicate, timeout: float = 3.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.02)
    return False


def test_link_tracks_heartbeat_requests_streams_and_survives_noise(udp_port):
    events: list[str] = []
    messages: list = []
    config = LinkConfig(
        f"udpin:127.0.0.1:{udp_port}",
        heartbeat_period_s=0.2,
        heartbeat_timeout_s=0.6,
        stream_rates_hz={"ATTITUDE": 20.0, "HEARTBEAT": 2.0},
    )
    with MavlinkLink(config, messages.append, events.append) as link:
        vehicle = FakeVehicle(udp_port)
        try:
            # The fake vehicle must first say something so udpin learns its address.
            vehicle.beating.set()
            assert wait_for(lambda: events == ["up"])
            assert wait_for(lambda: any(m.get_type() == "HEARTBEAT" for m in vehicle.received))
            ours = next(m for m in vehicle.received if m.get_type() == "HEARTBEAT")
            assert ours.type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER
            assert ours.get_srcComponent() == mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
            assert wait_for(
                lambda: sum(m.get_type() == "COMMAND_LONG" for m in vehicle.received) >= 2
            )
            requested = {
                int(m.param1): m.param2 for m in vehicle.received if m.get_type() == "COMMAND_LONG"
            }
            assert requested[mavlink.MAVLINK_MSG_ID_ATTITUDE] == pytest.approx(50000.0)
            assert requested[mavlink.MAVLINK_MSG_ID_HEARTBEAT] == pytest.approx(500000.0)

            # Noise: random bytes, a MAVLink 2 header with a broken CRC, a truncated frame.
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as noise:
                good = mavlink.MAVLink_heartbeat_message(2, 3, 0, 4, 4, 3).pack(
                    mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
                )
                broken = bytearray(good)
                broken[-1] ^= 0xFF
                for payload in (bytes(range(256)) * 4, bytes(broken), good[:7], b"\xfd" * 50):
                    noise.sendto(payload, ("127.0.0.1", udp_port))
            assert wait_for(lambda: link.counters.malformed > 0)
            received_before = link.counters.received
            assert wait_for(lambda: link.counters.received > received_before + 3)

            vehicle.beating.clear()
            assert wait_for(lambda: events[-1:] == ["lost"])
            assert not link.monitor.connected
            vehicle.beating.set()
            assert wait_for(lambda: events[-1:] == ["recovered"])
            # Streams are requested again after recovery.
            assert link.counters.stream_requests_sent == 4
        finally:
            vehicle.close()


def test_link_over_tcp_like_sitl(tcp_port):
    # SITL serves MAVLink on tcp:5760; the gateway connects as a client.
    vehicle = FakeVehicle(tcp_port, scheme="tcpin")
    vehicle.beating.set()
    events: list[str] = []
    try:
        with MavlinkLink(LinkConfig(f"tcp:127.0.0.1:{tcp_port}"), lambda m: None, events.append):
            assert wait_for(lambda: events == ["up"], timeout=5.0)
            assert wait_for(lambda: any(m.get_type() == "COMMAND_LONG" for m in vehicle.received))
    finally:
        vehicle.close()
