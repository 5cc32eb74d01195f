"""The MAVLink link to the autopilot: connection, heartbeats both ways, stream requests, parsing.

One I/O thread reads the link and sends the 1 Hz heartbeat; every valid message goes to a callback,
every byte pymavlink cannot parse is counted and skipped, so a noisy link never stops the gateway.
"""

from __future__ import annotations

import logging
import os
import re
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

os.environ.setdefault("MAVLINK20", "1")  # must precede the pymavlink import: MAVLink 2 framing

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

logger = logging.getLogger(__name__)

DEFAULT_STREAM_RATES_HZ = {
    "LOCAL_POSITION_NED": 30.0,
    "ATTITUDE": 30.0,
    "SYS_STATUS": 2.0,
    "HEARTBEAT": 1.0,
}

_NETWORK = re.compile(r"^(udpin|udpout|udp|tcp|tcpin):([^:]+):(\d{1,5})$")
_SERIAL = re.compile(r"^(?:serial:)?(/dev/[^:]+|COM\d+)(?::(\d+))?$")


@dataclass(frozen=True)
class Connection:
    """A parsed connection string: what pymavlink opens, and the baud rate for a serial device."""

    device: str
    baud: int
    serial: bool


def parse_connection(text: str, default_baud: int = 115200) -> Connection:
    """Parse `udpin:HOST:PORT`, `udpout:HOST:PORT`, `tcp:HOST:PORT`, `tcpin:HOST:PORT`, or a serial
    device (`/dev/ttyACM0`, `serial:/dev/ttyUSB0:921600`, `COM3`). Raises ValueError naming the
    accepted forms."""
    network = _NETWORK.match(text)
    if network:
        if not 0 < int(network.group(3)) < 65536:
            raise ValueError(f"MAVLink connection {text!r}: port must be 1..65535")
        return Connection(device=text, baud=default_baud, serial=False)
    serial = _SERIAL.match(text)
    if serial:
        baud = int(serial.group(2)) if serial.group(2) else default_baud
        if baud <= 0:
            raise ValueError(f"MAVLink connection {text!r}: baud rate must be positive")
        return Connection(device=serial.group(1), baud=baud, serial=True)
    raise ValueError(
        f"MAVLink connection {text!r} not understood: expected udpin:HOST:PORT, udpout:HOST:PORT, "
        "tcp:HOST:PORT, tcpin:HOST:PORT or a serial device such as /dev/ttyACM0[:BAUD]"
    )


@dataclass(frozen=True)
class LinkConfig:
    """How to reach the autopilot and who we are on the link.

    connection: see parse_connection. source_system/source_component: our ids (a companion
    computer shares the vehicle's system id and uses MAV_COMP_ID_ONBOARD_COMPUTER, 191).
    target_system/target_component: the autopilot. heartbeat_timeout_s: silence after which the
    link counts as lost. stream_rates_hz: message name -> rate requested with
    MAV_CMD_SET_MESSAGE_INTERVAL each time the link comes up.
    """

    connection: str
    baud: int = 115200
    source_system: int = 1
    source_component: int = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
    target_system: int = 1
    target_component: int = mavlink.MAV_COMP_ID_AUTOPILOT1
    heartbeat_period_s: float = 1.0
    heartbeat_timeout_s: float = 3.0
    stream_rates_hz: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_STREAM_RATES_HZ))

    def __post_init__(self) -> None:
        parse_connection(self.connection, self.baud)
        for name, value in (
            ("source_system", self.source_system),
            ("target_system", self.target_system),
        ):
            if not 1 <= value <= 255:
                raise ValueError(f"LinkConfig.{name} must be 1..255, got {value}")
        for name, value in (
            ("source_component", self.source_component),
            ("target_component", self.target_component),
        ):
            if not 0 <= value <= 255:
                raise ValueError(f"LinkConfig.{name} must be 0..255, got {value}")
        if self.heartbeat_period_s <= 0 or self.heartbeat_timeout_s <= self.heartbeat_period_s:
            raise ValueError(
                "LinkConfig: need 0 < heartbeat_period_s < heartbeat_timeout_s, got "
                f"{self.heartbeat_period_s} and {self.heartbeat_timeout_s}"
            )
        for name, rate in self.stream_rates_hz.items():
            if f"MAVLINK_MSG_ID_{name}" not in vars(mavlink):
                raise ValueError(f"LinkConfig.stream_rates_hz: unknown MAVLink message {name!r}")
            if not 0 < rate <= 500:
                raise ValueError(f"LinkConfig.stream_rates_hz[{name!r}] must be in (0, 500] Hz")


class HeartbeatMonitor:
    """Tracks the vehicle's heartbeat: link up, lost after a timeout, recovered.

    Pure: times are passed in [s, monotonic]. update() returns "up" (first heartbeat), "lost" or
    "recovered" when the state changes, else None.
    """

    def __init__(self, timeout_s: float) -> None:
        self.timeout_s = timeout_s
        self.last_heartbeat: float | None = None
        self.connected = False
        self.ever_connected = False
        self.losses = 0

    def heartbeat(self, now: float) -> str | None:
        self.last_heartbeat = now
        if self.connected:
            return None
        self.connected = True
        event = "recovered" if self.ever_connected else "up"
        self.ever_connected = True
        return event

    def update(self, now: float) -> str | None:
        if self.connected and self.age(now) > self.timeout_s:
            self.connected = False
            self.losses += 1
            return "lost"
        return None

    def age(self, now: float) -> float:
        """Seconds since the last heartbeat (inf before the first one)."""
        return float("inf") if self.last_heartbeat is None else now - self.last_heartbeat


def message_interval_command(
    message_name: str, rate_hz: float, target_system: int, target_component: int
) -> mavlink.MAVLink_command_long_message:
    """COMMAND_LONG MAV_CMD_SET_MESSAGE_INTERVAL: param1 message id, param2 interval [us]."""
    message_id = vars(mavlink)[f"MAVLINK_MSG_ID_{message_name}"]
    interval_us = 1e6 / rate_hz
    return mavlink.MAVLink_command_long_message(
        target_system,
        target_component,
        mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
        0,
        float(message_id),
        interval_us,
        0,
        0,
        0,
        0,
        0,
    )


@dataclass
class LinkCounters:
    """What the link has seen: valid messages, bytes it could not parse, sequence gaps, errors."""

    received: int = 0
    malformed: int = 0
    sequence_lost: int = 0
    read_errors: int = 0
    sent: int = 0
    send_errors: int = 0
    heartbeats_sent: int = 0
    stream_requests_sent: int = 0


class MavlinkLink:
    """A running MAVLink connection with one I/O thread.

    on_message(msg) runs on the I/O thread for each valid message (keep it short: no blocking);
    on_link_event(event) gets "up", "lost", "recovered". send() may be called from any thread.
    """

    def __init__(
        self,
        config: LinkConfig,
        on_message: Callable[[mavlink.MAVLink_message], None],
        on_link_event: Callable[[str], None] | None = None,
    ) -> None:
        self.config = config
        self.connection = parse_connection(config.connection, config.baud)
        self._on_message = on_message
        self._on_link_event = on_link_event
        self.monitor = HeartbeatMonitor(config.heartbeat_timeout_s)
        self.counters = LinkCounters()
        self._send_lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._last_error_log = 0.0
        self._boot = time.monotonic()
        self._conn = mavutil.mavlink_connection(
            self.connection.device,
            baud=self.connection.baud,
            source_system=config.source_system,
            source_component=config.source_component,
            dialect="ardupilotmega",
            robust_parsing=True,
            autoreconnect=self.connection.device.startswith("tcp:"),
        )
        # Pin MAVLink 2: pymavlink otherwise guesses the version from the first byte it sees, and
        # that byte may be noise.
        self._conn.first_byte = False
        self._datagrams = self.connection.device.startswith("udp")
        self._conn.mav.robust_parsing = True

    def start(self) -> MavlinkLink:
        self._thread = threading.Thread(target=self._run, name="mavlink-io", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._conn.close()

    def __enter__(self) -> MavlinkLink:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def time_boot_ms(self) -> int:
        """Milliseconds since this link was opened (the time_boot_ms we put in messages)."""
        return int((time.monotonic() - self._boot) * 1000) & 0xFFFFFFFF

    def send(self, message: mavlink.MAVLink_message) -> bool:
        """Send one message; False (counted, logged) if the transport refused it."""
        with self._send_lock:
            try:
                self._conn.mav.send(message)
            except (OSError, mavlink.MAVError) as error:
                self.counters.send_errors += 1
                self._log_error("send %s failed: %s", message.get_type(), error)
                return False
            self.counters.sent += 1
        return True

    def request_streams(self) -> None:
        """Ask the autopilot for every configured stream at its rate (MAV_CMD_SET_MESSAGE_INTERVAL)."""
        for name, rate in self.config.stream_rates_hz.items():
            self.send(
                message_interval_command(
                    name, rate, self.config.target_system, self.config.target_component
                )
            )
            self.counters.stream_requests_sent += 1

    def _send_heartbeat(self) -> None:
        self.send(
            mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                mavlink.MAV_AUTOPILOT_INVALID,
                0,
                0,
                mavlink.MAV_STATE_ACTIVE,
                3,
            )
        )
        self.counters.heartbeats_sent += 1

    def _is_vehicle_heartbeat(self, message: mavlink.MAVLink_message) -> bool:
        return (
            message.get_type() == "HEARTBEAT"
            and message.get_srcSystem() == self.config.target_system
            and message.get_srcComponent() == self.config.target_component
            and message.type not in (mavlink.MAV_TYPE_GCS, mavlink.MAV_TYPE_ONBOARD_CONTROLLER)
        )

    def _run(self) -> None:
        next_heartbeat = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_heartbeat:
                self._send_heartbeat()
                next_heartbeat = now + self.config.heartbeat_period_s
            self._emit(self.monitor.update(now))
            message = self._receive()
            if message is None:
                self._conn.select(0.01)
                continue
            if message.get_type() == "BAD_DATA":
                self.counters.malformed += 1
                continue
            self.counters.received += 1
            self.counters.sequence_lost = self._conn.mav_loss
            if self._is_vehicle_heartbeat(message):
                self._emit(self.monitor.heartbeat(time.monotonic()))
            try:
                self._on_message(message)
            except Exception:
                # A bug in a handler must not take the link down with it.
                logger.exception("handler failed on %s", message.get_type())

    def _receive(self) -> mavlink.MAVLink_message | None:
        mav = self._conn.mav
        try:
            message = mav.parse_char(b"")  # a frame still buffered from the last read
            if message is None:
                if self._datagrams and mav.buf_len() > 0:
                    # A UDP datagram never splits a frame, so bytes left over from the previous
                    # datagram are junk; without this a fake length byte in noise would swallow
                    # the next real frames (and their heartbeats) until its length is reached.
                    self.counters.malformed += 1
                    self._reset_parser()
                data = self._conn.recv(mav.bytes_needed())
                if not data:
                    return None
                message = mav.parse_char(data)
        except (mavlink.MAVError, ValueError, IndexError, TypeError, struct.error) as error:
            # Garbage that pymavlink's robust parser still trips over: count it and go on.
            self.counters.malformed += 1
            self._log_error("malformed MAVLink: %s", error)
            self._reset_parser()
            return None
        except OSError as error:
            self.counters.read_errors += 1
            self._log_error("link read failed: %s", error)
            time.sleep(0.1)
            return None
        if message is not None:
            self._conn.post_message(message)
        return message

    def _reset_parser(self) -> None:
        self._conn.mav.buf = bytearray()
        self._conn.mav.buf_index = 0

    def _emit(self, event: str | None) -> None:
        if event is None:
            return
        logger.log(logging.WARNING if event == "lost" else logging.INFO, "vehicle link %s", event)
        if event in ("up", "recovered"):
            self.request_streams()
        if self._on_link_event is not None:
            self._on_link_event(event)

    def _log_error(self, text: str, *args: object) -> None:
        # Rate-limited: a flood of noise must not flood the log as well.
        now = time.monotonic()
        if now - self._last_error_log > 5.0:
            self._last_error_log = now
            logger.warning(text, *args)
