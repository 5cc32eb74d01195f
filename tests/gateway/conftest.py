"""Shared helpers for the gateway tests: free ports, a raw MAVLink peer playing the vehicle, small
ESDF maps."""

import os
import select
import socket
import threading
import time

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@pytest.fixture
def udp_port() -> int:
    return free_udp_port()


@pytest.fixture
def tcp_port() -> int:
    return free_tcp_port()


class UdpRelay:
    """A UDP relay between a vehicle (sending to ``port``) and a gateway listening on
    ``gateway_port``, whose ``cut`` event drops everything: a link outage on demand; ``drop``
    (datagram -> bool) drops chosen messages."""

    def __init__(self, gateway_port: int) -> None:
        self.vehicle_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.vehicle_side.bind(("127.0.0.1", 0))
        self.port = self.vehicle_side.getsockname()[1]
        self.gateway_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.gateway_side.bind(("127.0.0.1", 0))
        self.gateway = ("127.0.0.1", gateway_port)
        self.vehicle = None
        self.cut = threading.Event()
        # Optional filter of vehicle -> gateway datagrams: True drops one (a message that never comes).
        self.drop = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select([self.vehicle_side, self.gateway_side], [], [], 0.1)
            for sock in ready:
                data, address = sock.recvfrom(65535)
                if self.cut.is_set():
                    continue
                if sock is self.vehicle_side:
                    self.vehicle = address
                    drop = self.drop
                    if drop is not None and drop(data):
                        continue
                    self.gateway_side.sendto(data, self.gateway)
                elif self.vehicle is not None:
                    self.vehicle_side.sendto(data, self.vehicle)

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        self.vehicle_side.close()
        self.gateway_side.close()


class Stack:
    """Router + simulated Copter + gateway in this process, and a client node for the test."""

    def __init__(self, gateway_mavlink: str, sim_mavlink: str, **gateway_fields) -> None:
        import zenoh

        from trustnav_bus import BusSettings, Node
        from trustnav_bus.router import router_config
        from trustnav_gateway.service import Gateway, GatewaySettings

        # A companion computer may have the gateway without the sim: these tests need both.
        MavlinkVehicle = pytest.importorskip("trustnav_sim.mavlink_vehicle").MavlinkVehicle

        self.endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
        self.router = zenoh.open(router_config([self.endpoint]))
        self.sim = MavlinkVehicle(sim_mavlink)
        self.sim_thread = threading.Thread(target=self.sim.run, daemon=True)
        self.sim_thread.start()

        def bus(name: str) -> BusSettings:
            return BusSettings(connect=[self.endpoint], namespaces=["uav1"], instance=name)

        self.settings = GatewaySettings(mavlink=gateway_mavlink, bus=bus("gw"), **gateway_fields)
        self.gateway_node = Node("vehicle_gateway", self.settings.bus, handle_signals=False)
        self.gateway_node.__enter__()
        self.gateway = Gateway(self.settings, self.gateway_node)
        self.gateway_thread = threading.Thread(target=self.gateway.run, daemon=True)
        self.gateway_thread.start()
        self.client = Node("test_client", bus("client"), handle_signals=False)
        self.client.__enter__()

    def close(self) -> None:
        self.client.__exit__(None, None, None)
        self.gateway_node.stop()
        self.gateway_thread.join(timeout=3.0)
        self.gateway_node.__exit__(None, None, None)
        self.sim.stop()
        self.sim_thread.join(timeout=3.0)
        self.router.close()


def wait_until(predicate, timeout: float = 5.0, period: float = 0.05) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(period)
    return False


#: The test maps' grid: 6 x 4 x 3 m at 0.1 m, voxel (0, 0, 0) centred at (-2, -2, 0).
MAP_ORIGIN = (-2.0, -2.0, 0.0)
MAP_SHAPE = (60, 40, 30)
MAP_RESOLUTION = 0.1


def cell(x: float, axis: int = 0) -> int:
    """Index along ``axis`` of the test grid's voxel whose cell contains coordinate ``x`` [m]."""
    return int(np.floor((x - MAP_ORIGIN[axis]) / MAP_RESOLUTION + 0.5))


def esdf_map(stamp_ns: int, voxels=(), free: float = 1.0):
    """An EsdfMap on the test grid, float16 as the mapping sends it: ``free`` [m] everywhere but
    where ``voxels`` ((index expression, hard distance [m]), ...) say otherwise."""
    from trustnav_schemas.messages import EsdfMap

    hard = np.full(MAP_SHAPE, free, dtype=np.float16)
    for index, value in voxels:
        hard[index] = value
    return EsdfMap(
        stamp_ns=stamp_ns,
        source_frame_id=0,
        origin=MAP_ORIGIN,
        resolution_m=MAP_RESOLUTION,
        truncation_m=2.0,
        hard=hard,
        soft=hard.copy(),
        observed=np.ones(MAP_SHAPE, dtype=np.uint8),
        used_reliability=True,
    )


def wall_x(x0: float, x1: float | None = None):
    """Index expression of the full-height, full-width slab of cells from x0 to x1 [m]."""
    return (slice(cell(x0), cell(x0 if x1 is None else x1) + 1), slice(None), slice(None))


def mavlink_message_id(datagram: bytes) -> int | None:
    """The message id of a datagram holding one MAVLink 1 or 2 frame (None: not MAVLink)."""
    if len(datagram) >= 10 and datagram[0] == 0xFD:
        return int.from_bytes(datagram[7:10], "little")
    if len(datagram) >= 6 and datagram[0] == 0xFE:
        return datagram[5]
    return None
