"""Runs the demo: every service as its own process, a mission flown over the bus, a report.

The demo itself is only a client of the stack: it starts the processes (through the same
Supervisor as `trustnav up`), waits for each service's liveliness token, then commands the
vehicles and publishes goals exactly as an operator's tool would, and watches the bus.
"""

import itertools
import json
import logging
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from trustnav.demo.report import VEHICLE_RADIUS_M, FlightLog, plot, summarise
from trustnav.launcher import Launcher, ServiceEntry, UpConfig
from trustnav_bus import BusSettings, Node, RequestError
from trustnav_schemas import keys
from trustnav_schemas.messages import (
    CommandResult,
    Goal,
    ReliabilityMap,
    RgbdFrame,
    ServiceStatus,
    Trajectory,
    VehicleCommand,
    VehicleState,
)

log = logging.getLogger(__name__)

MAVLINK_BASE_PORT = 14650
SNAPSHOT_PERIOD_S = 6.0


class DemoError(RuntimeError):
    """The demo could not run (a service did not come up, a command was refused…)."""


@dataclass
class DemoConfig:
    scene_file: Path | None = None
    seed: int = 0
    start: tuple[float, float, float] | None = None
    goal: tuple[float, float, float] | None = None
    out_dir: Path | None = None
    vehicles: int = 1
    timeout_s: float = 240.0
    camera_rate_hz: float = 8.0
    takeoff_altitude_m: float = 1.5
    goal_tolerance_m: float = 0.4
    startup_timeout_s: float = 120.0
    kill: list[tuple[str, float]] = field(default_factory=list)
    port: int | None = None
    # A 240 s flight's recording reaches about 1.3 GB, and a full disk would lose the report
    # after the flight. 0: no check.
    min_free_gb: float = 2.0


def check_free_space(run_dir: Path, min_free_gb: float) -> None:
    """Refuse to start a flight whose recording may not fit: DemoError when the file system of
    ``run_dir`` has less than ``min_free_gb`` free."""
    import shutil

    if min_free_gb <= 0:
        return
    free_gb = shutil.disk_usage(run_dir).free / 1e9
    if free_gb < min_free_gb:
        raise DemoError(
            f"only {free_gb:.1f} GB free under {run_dir}, the demo wants {min_free_gb:.1f} GB "
            "(a flight's recording reaches 1.3 GB): free some space, e.g. old runs/, or pass "
            "--min-free-gb 0"
        )


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _namespaces(count: int) -> list[str]:
    return [f"uav{i + 1}" for i in range(count)]


def _vehicle_starts(scene, count: int, start) -> list[tuple[float, float, float]]:
    base = np.asarray(start, dtype=float)
    # Extra vehicles start 1.2 m to the side of the first, on the ground below their start.
    return [tuple(base + np.array([0.0, 1.2 * i * (-1) ** i, 0.0])) for i in range(count)]


#: [m] the gateway refuses a plan through a voxel whose hard distance is at or below this: one
#: voxel of the mapping's 0.1 m grid, so a plan may not pass through a voxel beside an obstacle
#: voxel. The planner keeps its radius where it can; where no candidate does it sends the
#: cheapest, reported as degraded, and with 0 the gateway flies one that reads 0.10 m beside
#: mirror_corridor's lintel (0.07 m of true clearance: a contact). With the body's 0.2 m, two
#: voxels, the vehicle holds beside the phantom obstacles near that scene's goal.
OCCUPANCY_CLEARANCE_M = 0.1

#: [m] the room's faces are pulled in by this much for the gateway's geofence
GEOFENCE_MARGIN_M = 0.3


def geofences(bounds) -> tuple[dict, dict]:
    """(gateway, planner) geofence settings for a scene's room ``bounds``. The gateway refuses a
    plan with a waypoint outside the room less GEOFENCE_MARGIN_M; the planner keeps its vehicle
    radius (costs.radius_m, 0.3 m) from its own fence, which is the gateway's grown by
    VEHICLE_RADIUS_M (0.2 m, the body the report checks for contact): every plan it may choose
    then lies 0.1 m or more inside the gateway's. (With the room itself as the planner's fence,
    plans 0.2-0.3 m from a wall were made and refused, and the vehicle held in place.)"""
    (x0, y0, _), (x1, y1, z1) = bounds
    m, r = GEOFENCE_MARGIN_M, VEHICLE_RADIUS_M
    gateway = {"geofence_min": [x0 + m, y0 + m, 0.0], "geofence_max": [x1 - m, y1 - m, z1 - m]}
    planner = {
        "geofence_min": [x0 + m - r, y0 + m - r, 0.0],  # and off the floor by r
        "geofence_max": [x1 - m + r, y1 - m + r, z1 - m + r],
    }
    return gateway, planner


def _services(
    config: DemoConfig, run_dir: Path, scene_path: Path, starts, goal
) -> list[ServiceEntry]:
    namespaces = _namespaces(config.vehicles)
    all_ns = json.dumps(namespaces)
    # The gateway refuses a plan that would leave the room (through a ceiling the map has not
    # seen); the planner's fence matches it (geofences). It also refuses one through a voxel next
    # to a mapped obstacle (OCCUPANCY_CLEARANCE_M).
    gateway_fence, planner_fence = geofences(json.loads(scene_path.read_text())["bounds"])
    supervisor = {**gateway_fence, "occupancy_clearance_m": OCCUPANCY_CLEARANCE_M}
    geofence = {"TRUSTNAV_GATEWAY_SUPERVISOR": json.dumps(supervisor)}
    entries: list[ServiceEntry] = []
    for i, ns in enumerate(namespaces):
        port = MAVLINK_BASE_PORT + 10 * i + (config.port or 0) % 1000
        start = starts[i]
        yaw = float(np.arctan2(goal[1] - start[1], goal[0] - start[0]))
        vehicle_config = run_dir / f"sim_vehicle_{ns}.json"
        vehicle_config.write_text(json.dumps({"start": [start[0], start[1], 0.0], "yaw": yaw}))
        entries.append(
            ServiceEntry(
                name=f"sim_vehicle_{ns}",
                command=_trustnav(
                    "service",
                    "sim_vehicle",
                    "--mavlink",
                    f"udpout:127.0.0.1:{port}",
                    "--config",
                    str(vehicle_config),
                    "--namespace",
                    ns,
                ),
            )
        )
        entries.append(
            ServiceEntry(
                name=f"vehicle_gateway_{ns}",
                command=_trustnav(
                    "service",
                    "vehicle_gateway",
                    "--mavlink",
                    f"udpin:127.0.0.1:{port}",
                    "--namespace",
                    ns,
                ),
                env=geofence,
            )
        )
    shared = {"TRUSTNAV_BUS_NAMESPACES": all_ns}
    # The planner knows the fence too, so a wall or a ceiling the camera has not seen still
    # bounds the plans.
    planner_env = {
        **shared,
        "TRUSTNAV_PLANNER_PLANNER": json.dumps({"route_subgoals": True, **planner_fence}),
    }
    entries += [
        ServiceEntry(
            name="sim_camera",
            command=_trustnav(
                "service",
                "sim_camera",
                "--scene",
                str(scene_path),
                "--rate",
                str(config.camera_rate_hz),
            ),
            env=shared,
        ),
        ServiceEntry(name="reliability", command=_trustnav("service", "reliability"), env=shared),
        ServiceEntry(name="mapping", command=_trustnav("service", "mapping"), env=shared),
        ServiceEntry(name="planner", command=_trustnav("service", "planner"), env=planner_env),
        ServiceEntry(
            name="recorder",
            command=_trustnav("service", "recorder", "--output", str(run_dir / "flight.mcap")),
            env=shared,
        ),
    ]
    return entries


def _trustnav(*args: str) -> list[str]:
    import sys

    return [sys.executable, "-m", "trustnav", *args]


#: liveliness service name of each supervised process (per namespace where it serves one)
def _expected_tokens(namespaces: list[str]) -> dict[str, tuple[str, str]]:
    expected = {}
    for ns in namespaces:
        expected[f"sim_vehicle_{ns}"] = (ns, "sim_vehicle")
        expected[f"vehicle_gateway_{ns}"] = (ns, "vehicle_gateway")
    for name in ("sim_camera", "reliability", "mapping", "planner", "recorder"):
        expected[name] = (namespaces[0], name)
    return expected


def _tail(path: Path, lines: int = 15) -> str:
    if not path.exists():
        return "(no log)"
    return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])


class _Watcher:
    """Collects states, plans, snapshots and statuses of every namespace from the bus."""

    def __init__(self, node: Node, namespaces: list[str]):
        self.logs = {ns: FlightLog(ns) for ns in namespaces}
        self._lock = threading.Lock()
        self._frames: dict[str, dict[int, RgbdFrame]] = {ns: {} for ns in namespaces}
        self._last_snapshot: dict[str, float] = dict.fromkeys(namespaces, 0.0)
        for ns in namespaces:
            node.subscribe(
                keys.VEHICLE_STATE.at(ns), lambda m, ns=ns: self._state(ns, m), queue_size=512
            )
            node.subscribe(
                keys.PLANNER_TRAJECTORY.at(ns), lambda m, ns=ns: self._plan(ns, m), queue_size=256
            )
            node.subscribe(
                keys.CAMERA_RGBD.at(ns), lambda m, ns=ns: self._frame(ns, m), queue_size=4
            )
            node.subscribe(
                keys.RELIABILITY_MAP.at(ns), lambda m, ns=ns: self._map(ns, m), queue_size=4
            )
            node.session.declare_subscriber(
                f"{keys.ROOT}/{ns}/{keys.STATUS_STREAM}/**", self._status
            )

    def _state(self, ns: str, state: VehicleState) -> None:
        with self._lock:
            self.logs[ns].states.append(state)

    def _plan(self, ns: str, plan: Trajectory) -> None:
        with self._lock:
            self.logs[ns].plans.append(plan)

    def _frame(self, ns: str, frame: RgbdFrame) -> None:
        with self._lock:
            frames = self._frames[ns]
            frames[frame.frame_id] = frame
            for old in sorted(frames)[:-8]:
                del frames[old]

    def _map(self, ns: str, reliability: ReliabilityMap) -> None:
        now = time.monotonic()
        with self._lock:
            frame = self._frames[ns].get(reliability.source_frame_id)
            if frame is not None and now - self._last_snapshot[ns] >= SNAPSHOT_PERIOD_S:
                self.logs[ns].snapshots.append((frame, reliability))
                self._last_snapshot[ns] = now

    def _status(self, sample) -> None:
        from trustnav_schemas import codec

        try:
            status = codec.decode(sample.payload.to_bytes(), ServiceStatus)
        except codec.DecodeError:
            return
        with self._lock:
            for log_ in self.logs.values():
                if log_.namespace in status.namespaces:
                    log_.statuses[(status.service, status.instance)] = status

    def latest(self, ns: str) -> VehicleState | None:
        with self._lock:
            states = self.logs[ns].states
            return states[-1] if states else None


def _command(node: Node, ns: str, action: str, command_id: int, **kwargs) -> CommandResult:
    command = VehicleCommand(
        stamp_ns=time.time_ns(), command_id=command_id, action=action, source="demo", **kwargs
    )
    last_error = None
    for _ in range(5):
        try:
            result = node.request(keys.VEHICLE_COMMAND.at(ns), command, timeout=5.0)
        except RequestError as error:
            last_error = str(error)
            time.sleep(1.0)
            continue
        if not result.accepted:
            raise DemoError(f"{ns}: {action} refused: {result.result} {result.message}")
        return result
    raise DemoError(f"{ns}: {action} got no answer: {last_error}")


def _wait(predicate, timeout: float, node: Node, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise DemoError(f"timed out after {timeout:.0f} s waiting for {what}")
        if node.wait(0.1):
            raise DemoError("interrupted")


def run_demo(config: DemoConfig, progress=print) -> list[dict]:
    """Fly the demo; returns one summary per vehicle (also written to summary.json)."""
    from trustnav.demo.world import demo_scene
    from trustnav_sim.scene import load_scene, save_scene
    from trustnav_sim.truth import TrueDistanceField

    scene = load_scene(config.scene_file) if config.scene_file else demo_scene(config.seed)
    start = config.start or scene.start
    goal = config.goal or scene.goal
    if start is None or goal is None:
        raise DemoError(
            f"scene {scene.name} has no start/goal: give --start x,y,z and --goal x,y,z"
        )
    truth = TrueDistanceField(scene)
    for label, point in (("start", start), ("goal", goal)):
        clearance = float(truth.distance(np.asarray([point], dtype=float))[0])
        if clearance < 0.4:
            raise DemoError(
                f"{label} {point} is only {clearance:.2f} m from the scene's geometry (need 0.4 m)"
            )
    run_dir = config.out_dir or Path("runs") / time.strftime("%Y%m%d-%H%M%S")
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise DemoError(
            f"cannot make the run folder {run_dir}: {error.strerror or error}"
        ) from None
    check_free_space(run_dir, config.min_free_gb)
    scene_path = run_dir / "scene.json"
    save_scene(scene, scene_path)
    namespaces = _namespaces(config.vehicles)
    starts = _vehicle_starts(scene, config.vehicles, start)
    port = config.port or _free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    import os

    env = {**os.environ, "TRUSTNAV_BUS_CONNECT": json.dumps([endpoint])}
    up_config = UpConfig(
        router={"listen": [endpoint]}, services=_services(config, run_dir, scene_path, starts, goal)
    )
    launcher = Launcher(up_config, env=env, log_dir=run_dir / "logs")
    launcher_thread = threading.Thread(target=launcher.run, name="launcher", daemon=True)
    started = time.monotonic()
    progress(f"demo: {scene.name}, {config.vehicles} vehicle(s), run folder {run_dir}")
    launcher_thread.start()
    settings = BusSettings(connect=[endpoint], namespaces=namespaces, instance="demo")
    summaries: list[dict] = []
    try:
        with Node("demo", settings) as node:
            watcher = _Watcher(node, namespaces)
            _await_services(node, namespaces, run_dir, config.startup_timeout_s, progress)
            progress(f"demo: all services up after {time.monotonic() - started:.0f} s")
            _fly(node, watcher, namespaces, starts, goal, config, launcher, progress)
            node.wait(1.0)
        duration = time.monotonic() - started
        for ns in namespaces:
            summaries.append(
                {
                    "namespace": ns,
                    **summarise(
                        watcher.logs[ns], truth.distance, goal, config.goal_tolerance_m, duration
                    ),
                }
            )
    finally:
        launcher.stop()
        launcher_thread.join(timeout=30)
    summary = (
        summaries[0]
        if len(summaries) == 1
        else {
            "reached": all(s["reached"] for s in summaries),
            "contact": any(s["contact"] for s in summaries),
            "min_clearance_m": min(s["min_clearance_m"] for s in summaries),
            "duration_s": summaries[0]["duration_s"],
            "path_length_m": sum(s["path_length_m"] for s in summaries),
            "replan_hz": round(float(np.mean([s["replan_hz"] for s in summaries])), 2),
            "services": summaries[0]["services"],
            "vehicles": summaries,
        }
    )
    summary["scene"] = scene.name
    summary["recording"] = str(run_dir / "flight.mcap")
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    plot(run_dir / "report.png", scene, list(watcher.logs.values()), summaries, truth.distance)
    return summaries


def _await_services(
    node: Node, namespaces: list[str], run_dir: Path, timeout: float, progress
) -> None:
    expected = _expected_tokens(namespaces)
    deadline = time.monotonic() + timeout
    while True:
        alive = set()
        for reply in node.session.liveliness().get(
            f"{keys.ROOT}/*/{keys.HEALTH_STREAM}/**", timeout=1.0
        ):
            if reply.ok is not None and (parsed := keys.parse_health_token(str(reply.ok.key_expr))):
                alive.add((parsed[0], parsed[1]))
        missing = [name for name, token in expected.items() if token not in alive]
        if not missing:
            return
        if time.monotonic() > deadline:
            details = "\n".join(
                f"--- {name} (last lines of logs/{name}.log):\n{_tail(run_dir / 'logs' / f'{name}.log')}"
                for name in missing
            )
            raise DemoError(
                f"service(s) did not come up within {timeout:.0f} s: {', '.join(missing)}\n{details}"
            )
        if node.wait(1.0):
            raise DemoError("interrupted")


def _fly(node, watcher, namespaces, starts, goal, config: DemoConfig, launcher, progress) -> None:
    """Take every vehicle off, fly it to its goal (each vehicle's goal is offset like its
    start), and land it; the events go to each vehicle's log."""
    commands = itertools.count(1)
    _take_off(node, watcher, namespaces, config, commands)
    progress("demo: airborne, flying to the goal")
    goals = {}
    for i, ns in enumerate(namespaces):
        offset = np.asarray(starts[i]) - np.asarray(starts[0])
        goals[ns] = tuple(float(v) for v in np.asarray(goal) + offset)
    _to_goals(node, watcher, namespaces, goals, config, launcher, progress)
    _land(node, watcher, namespaces, commands, progress)


def _take_off(node, watcher, namespaces, config: DemoConfig, commands) -> None:
    """GUIDED, arm and take off every vehicle, then wait until each is at its altitude."""
    for ns in namespaces:
        _wait(
            lambda ns=ns: watcher.latest(ns) is not None and watcher.latest(ns).link.connected,
            60,
            node,
            f"{ns} vehicle state",
        )
        for action, kwargs in (
            ("set_mode", {"mode": "GUIDED"}),
            ("arm", {}),
            ("takeoff", {"altitude_m": config.takeoff_altitude_m}),
        ):
            _command(node, ns, action, next(commands), **kwargs)
        watcher.logs[ns].events.append(f"armed and took off to {config.takeoff_altitude_m} m")
    for ns in namespaces:
        _wait(
            lambda ns=ns: watcher.latest(ns).pose.position[2] > config.takeoff_altitude_m - 0.2,
            60,
            node,
            f"{ns} to reach {config.takeoff_altitude_m} m",
        )


def _to_goals(node, watcher, namespaces, goals, config: DemoConfig, launcher, progress) -> None:
    """Publish each vehicle's goal (again every second: a restarted planner learns it again),
    kill services on the configured schedule, until every vehicle reached its goal or the
    timeout."""
    publishers = {ns: node.publisher(keys.PLANNER_GOAL.at(ns)) for ns in namespaces}
    flight_start = time.monotonic()
    for ns in namespaces:
        watcher.logs[ns].goal_sent_ns = time.time_ns()
    kills = sorted(config.kill, key=lambda k: k[1])
    last_goal_publish = 0.0
    while True:
        now = time.monotonic()
        if now - last_goal_publish >= 1.0:
            for ns in namespaces:
                if watcher.logs[ns].reached_ns is None:
                    publishers[ns].put(
                        Goal(
                            stamp_ns=time.time_ns(),
                            goal_id=1,
                            position=goals[ns],
                            tolerance_m=config.goal_tolerance_m,
                        )
                    )
            last_goal_publish = now
        while kills and now - flight_start >= kills[0][1]:
            service, _ = kills.pop(0)
            _kill(launcher, service, watcher, progress)
        for ns in namespaces:
            state, log = watcher.latest(ns), watcher.logs[ns]
            if log.reached_ns is None and state is not None:
                gap = np.linalg.norm(np.asarray(state.pose.position) - goals[ns])
                if gap <= config.goal_tolerance_m:
                    log.reached_ns = state.stamp_ns
                    log.events.append(f"goal reached after {now - flight_start:.1f} s")
                    progress(f"demo: {ns} reached the goal after {now - flight_start:.1f} s")
        if all(watcher.logs[ns].reached_ns is not None for ns in namespaces):
            return
        if now - flight_start > config.timeout_s:
            for ns in namespaces:
                if watcher.logs[ns].reached_ns is None:
                    watcher.logs[ns].events.append(
                        f"goal NOT reached within {config.timeout_s:.0f} s"
                    )
            progress(f"demo: timeout after {config.timeout_s:.0f} s")
            return
        if node.wait(0.1):
            raise DemoError("interrupted")


def _land(node, watcher, namespaces, commands, progress) -> None:
    """Land every vehicle, wait until landed, and disarm."""
    for ns in namespaces:
        watcher.logs[ns].land_sent_ns = time.time_ns()
        _command(node, ns, "land", next(commands))
    _wait(
        lambda: all(
            watcher.latest(ns).landed or watcher.latest(ns).pose.position[2] < 0.15
            for ns in namespaces
        ),
        60,
        node,
        "landing",
    )
    try:
        # Near the floor is not yet landed: the autopilot refuses to disarm until its landing
        # detector settles (about a second after touch-down in the sim).
        _wait(lambda: all(watcher.latest(ns).landed for ns in namespaces), 10, node, "landed")
    except DemoError as error:
        if str(error) == "interrupted":
            raise
        progress(f"demo: {error}; disarming anyway")
    for ns in namespaces:
        watcher.logs[ns].events.append("landed")
        try:
            _command(node, ns, "disarm", next(commands))
        except DemoError as error:  # ArduPilot disarms by itself after landing
            watcher.logs[ns].events.append(f"disarm: {error}")


def _kill(launcher: Launcher, service: str, watcher: _Watcher, progress) -> None:
    for managed in launcher.processes:
        if managed.name == service and managed.process is not None:
            managed.process.kill()
            for log_ in watcher.logs.values():
                log_.events.append(f"killed {service} (pid {managed.process.pid}) mid-flight")
            progress(f"demo: killed {service} mid-flight")
            return
    progress(f"demo: no running process {service} to kill")
