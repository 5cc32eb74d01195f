"""One closed-loop flight in simulated time: the services' cores wired as the demo wires them.

Each stage is the core its service runs, fed what its service would receive:
- camera: `SimCamera.frame` from the newest vehicle/state (trustnav service sim_camera);
- reliability: `ReliabilityPredictor.predict` and the service's `to_message`;
- mapping: `MappingCore.update` centred by the service's `grid_centre`, and its `to_message`;
- planner: `Planner.plan` (or the classical search) at the service's replan rate, warm-started
  from its previous plan as the service does;
- gateway: the service's `Controller` (supervisor and setpoints) at its control rate, on the
  tracker's state of a `SimCopter` reached through MAVLink bytes (vehicle.py).

Time is simulated: the physics advances in fixed ticks; a stage that starts work at t publishes
its output at t plus its modelled compute delay (Latency) and takes no new input before then,
keeping only the newest input, as the services' latest-only subscriptions do. So a flight is a
function of its inputs alone, whatever the machine load or the number of workers.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from trustnav_eval.flights import stages
from trustnav_eval.flights.vehicle import SimulatedVehicle
from trustnav_gateway.control import Controller, vehicle_snapshot
from trustnav_mapping.core import MappingCore
from trustnav_planner.plan import Planner, PlanningError
from trustnav_schemas.messages import (
    EsdfMap,
    Goal,
    ReliabilityMap,
    RgbdFrame,
    Trajectory,
    VehicleCommand,
    VehicleState,
)
from trustnav_sim.mavlink_vehicle import SimVehicleConfig

logger = logging.getLogger(__name__)

#: Simulated time starts here [ns since the epoch]: every flight's stamps are the same numbers.
EPOCH_NS = 1_700_000_000_000_000_000
#: [s] the simulation tick: the simulated Copter's physics rate (200 Hz).
TICK_S = 0.005


@dataclass(frozen=True)
class Latency:
    """Modelled compute delay of each stage [ms], or ``measured``: each call's own wall time.

    Defaults: the medians of the p50s the demo's services reported (summary.json) over ten
    `trustnav demo` flights on dev-2c, every service and the simulated camera sharing its 2
    cores (2026-12-18; evaluation/README.md, "Agreement with the demo")."""

    render_ms: float = 109.0
    reliability_ms: float = 36.0
    mapping_ms: float = 49.0
    plan_ms: float = 86.0
    measured: bool = False

    def delay_s(self, stage: str, wall_s: float) -> float:
        """The simulated delay of one call of ``stage`` that took ``wall_s`` of real time."""
        if self.measured:
            return wall_s
        return getattr(self, f"{stage}_ms") * 1e-3


@dataclass(frozen=True)
class FlightSettings:
    """The mission and the services' rates, as `trustnav demo` runs them."""

    camera_rate_hz: float = 8.0
    replan_hz: float = 5.0
    gateway_rate_hz: float = 20.0
    takeoff_altitude_m: float = 1.5
    goal_tolerance_m: float = 0.4
    timeout_s: float | None = None  # None: auto_timeout of the flight's expert time
    latency: Latency = field(default_factory=Latency)


#: a flight given no timeout gets this many times its expert's time, and at least MIN_TIMEOUT_S
TIMEOUT_FACTOR = 4.0
MIN_TIMEOUT_S = 30.0


def auto_timeout(expert_time_s: float) -> float:
    """[s] from the goal to give up on a flight whose expert takes ``expert_time_s``."""
    return max(MIN_TIMEOUT_S, TIMEOUT_FACTOR * expert_time_s)


@dataclass
class FlightTrace:
    """What happened, in simulated seconds since the takeoff command.

    truth: (t, x, y, z, vx, vy, vz) of the simulated vehicle every 20 ms; plans: (t published,
    degraded, camera-to-trajectory [s]); events: (t, decision, reason) of the supervisor;
    goal_t / reached_t: when the goal was sent and reached (None: never)."""

    truth: list[tuple[float, ...]] = field(default_factory=list)
    plans: list[tuple[float, bool, float]] = field(default_factory=list)
    events: list[tuple[float, str, str]] = field(default_factory=list)
    plan_errors: int = 0
    goal_t: float | None = None
    reached_t: float | None = None
    end_t: float = 0.0
    wall_s: dict[str, float] = field(default_factory=dict)


@dataclass
class Stage:
    """A single-server stage: busy until its output is published; outputs wait in ``outbox``."""

    name: str
    busy_until: float = -math.inf
    outbox: list[tuple[float, object]] = field(default_factory=list)

    def idle(self, t: float) -> bool:
        return t >= self.busy_until - 1e-12

    def publish_at(self, release_t: float, message: object) -> None:
        self.busy_until = release_t
        self.outbox.append((release_t, message))

    def due(self, t: float) -> list[object]:
        out = [m for r, m in self.outbox if r <= t + 1e-12]
        self.outbox = [(r, m) for r, m in self.outbox if r > t + 1e-12]
        return out


@dataclass
class Components:
    """The stages' cores for one flight (built by the runner from the method and ablations).

    predictor: the reliability runtime, None when the method runs no reliability service.
    mapping: a fresh MappingCore, None without mapping; mapping_uses_reliability: 'full' maps.
    planner: a diffusion Planner (reset for this flight) or a SearchPlanner.
    planner_uses_esdf: False for methods that plan without a map (visual-only).
    camera: the scene's SimCamera; controller: the gateway's Controller; vehicle_config: the
    SimCopter's start; occupancy_check: whether the gateway gets the ESDF."""

    camera: object
    predictor: object | None
    mapping: MappingCore | None
    mapping_uses_reliability: bool
    planner: object
    planner_uses_esdf: bool
    controller: Controller
    vehicle_config: SimVehicleConfig
    occupancy_check: bool
    model_id: str = ""


def _ns(t: float) -> int:
    return EPOCH_NS + round(t * 1e9)


class Flight:
    """One flight's state: the stages, the newest message on each stream, the trace."""

    def __init__(
        self,
        components: Components,
        goal: tuple[float, float, float],
        settings: FlightSettings,
        on_message: Callable[[str, object, int], None] | None = None,
    ) -> None:
        self.c = components
        self.settings = settings
        self.goal_position = goal
        self.vehicle = SimulatedVehicle(components.vehicle_config)
        self.trace = FlightTrace()
        self.on_message = on_message or (lambda stream, message, stamp_ns: None)
        self.camera, self.reliability, self.mapping, self.planner = (
            Stage("render"),
            Stage("reliability"),
            Stage("mapping"),
            Stage("plan"),
        )
        self.state: VehicleState | None = None
        self.goal: Goal | None = None
        self.frames: dict[int, tuple[RgbdFrame, float]] = {}  # frame id -> (frame, capture t)
        self.new_frame: RgbdFrame | None = None
        self.maps: dict[int, ReliabilityMap] = {}
        self.reliability_latest: ReliabilityMap | None = None
        self.esdf: EsdfMap | None = None
        self.esdf_for_gateway: EsdfMap | None = None
        self.trajectories: list[Trajectory] = []
        self.previous: Trajectory | None = None
        self.frame_id = 0
        self.mapped_id = -1  # the newest frame the mapping took
        self.next_camera = 0.0
        self.next_gateway = 0.0
        self.next_plan = 0.0
        self.t0 = 0.0

    # -- the stages ---------------------------------------------------------------------------

    def _timed(self, stage: str, call):
        started = time.perf_counter()
        result = call()
        wall = time.perf_counter() - started
        self.trace.wall_s[stage] = self.trace.wall_s.get(stage, 0.0) + wall
        return result, self.settings.latency.delay_s(stage, wall)

    def _deliver(self, t: float) -> None:
        for frame in self.camera.due(t):
            self.frames[frame.frame_id] = (frame, self.frames[frame.frame_id][1])
            self.new_frame = frame
            self.on_message("camera/rgbd", frame, _ns(t))
        for rel in self.reliability.due(t):
            self.maps[rel.source_frame_id] = rel
            self.reliability_latest = rel
            self.on_message("reliability/map", rel, _ns(t))
        for esdf in self.mapping.due(t):
            self.esdf = esdf
            self.esdf_for_gateway = esdf
            self.on_message("mapping/esdf", esdf, _ns(t))
        for trajectory in self.planner.due(t):
            self.trajectories.append(trajectory)
            self.on_message("planner/trajectory", trajectory, _ns(t))

    def _gateway(self, t: float) -> None:
        now_ns = _ns(t)
        vehicle = self.vehicle
        snapshot = vehicle_snapshot(vehicle.tracker, vehicle.monitor.connected, t)
        controller = self.c.controller
        if self.esdf_for_gateway is not None and self.c.occupancy_check:
            controller.offer_map(self.esdf_for_gateway, now_ns, snapshot)
        self.esdf_for_gateway = None
        for trajectory in self.trajectories:
            controller.offer_trajectory(trajectory, now_ns, snapshot)
        self.trajectories = []
        decision, setpoint = controller.decide(now_ns, snapshot, vehicle.time_boot_ms())
        if setpoint is not None:
            vehicle.send(setpoint)
        for event in controller.supervisor.drain_events():
            self.trace.events.append((t - self.t0, event.decision, event.reason))
            self.on_message("vehicle/safety", event, now_ns)
        if vehicle.tracker.has_position:
            self.state = vehicle.tracker.vehicle_state(
                now_ns, vehicle.link_health(), decision.status
            )
            self.on_message("vehicle/state", self.state, now_ns)

    def _render(self, t: float) -> None:
        if self.state is None:
            return
        frame_id, now_ns, state = self.frame_id, _ns(t), self.state
        frame, delay = self._timed(
            "render", lambda: stages.render(self.c.camera, state, frame_id, now_ns)
        )
        self.frames[frame_id] = (frame, t)
        self.frame_id += 1
        # The camera renders while the next capture waits: frames are never queued behind it.
        self.camera.outbox.append((t + delay, frame))
        for old in [k for k in self.frames if k < frame_id - 16]:
            del self.frames[old]
        for old in [k for k in self.maps if k < frame_id - 16]:
            del self.maps[old]

    def _infer(self, t: float) -> None:
        frame, self.new_frame = self.new_frame, None
        message, delay = self._timed(
            "reliability", lambda: stages.infer(self.c.predictor, frame, 0)
        )
        # Stamped when it is published, as the service stamps it.
        message = message.model_copy(update={"stamp_ns": _ns(t + delay), "latency_ms": delay * 1e3})
        self.reliability.publish_at(t + delay, message)

    def _next_frame_to_map(self) -> RgbdFrame | None:
        """The newest delivered frame not yet mapped (with its reliability map for 'full')."""
        candidates = sorted((fid for fid in self.frames if fid > self.mapped_id), reverse=True)
        for fid in candidates:
            frame = self.frames[fid][0]
            if not self._delivered(fid):
                continue
            if self.c.mapping_uses_reliability and fid not in self.maps:
                continue
            return frame
        return None

    def _delivered(self, frame_id: int) -> bool:
        return all(m.frame_id != frame_id for _, m in self.camera.outbox)

    def _map(self, t: float, frame: RgbdFrame) -> None:
        self.mapped_id = frame.frame_id
        rel = self.maps.get(frame.frame_id) if self.c.mapping_uses_reliability else None
        position = self.state.pose.position if self.state is not None else None
        try:
            message, delay = self._timed(
                "mapping", lambda: stages.map_frame(self.c.mapping, frame, rel, position)
            )
        except ValueError as error:  # the service rejects the frame and goes on
            logger.debug("mapping rejected frame %d: %s", frame.frame_id, error)
            return
        self.mapping.publish_at(t + delay, message)

    def _plan(self, t: float) -> None:
        now_ns = _ns(t)
        esdf = self.esdf if self.c.planner_uses_esdf else None
        planner = self.c.planner

        def run():
            if isinstance(planner, Planner):
                return planner.plan(
                    self.state,
                    self.goal,
                    esdf,
                    self.reliability_latest,
                    now_ns=now_ns,
                    previous=self.previous,
                )
            return planner.plan(self.state, self.goal, esdf, now_ns)

        try:
            trajectory, delay = self._timed("plan", run)
        except PlanningError as error:
            self.trace.plan_errors += 1
            logger.debug("plan refused: %s", error)
            return
        self.previous = trajectory
        self.planner.publish_at(t + delay, trajectory)
        source = esdf.source_frame_id if esdf is not None else None
        if source is None and self.reliability_latest is not None:
            source = self.reliability_latest.source_frame_id
        captured = self.frames.get(source, (None, math.nan))[1] if source is not None else math.nan
        self.trace.plans.append((t + delay - self.t0, trajectory.degraded, t + delay - captured))

    # -- the mission ----------------------------------------------------------------------------

    def _tick(self, t: float) -> None:
        self._deliver(t)
        s = self.settings
        if t >= self.next_gateway - 1e-9:
            self._gateway(t)
            self.next_gateway += 1.0 / s.gateway_rate_hz
        if t >= self.next_camera - 1e-9:
            self._render(t)
            self.next_camera += 1.0 / s.camera_rate_hz
        if self.c.predictor is not None and self.new_frame is not None and self.reliability.idle(t):
            self._infer(t)
        if self.c.mapping is not None and self.mapping.idle(t):
            frame = self._next_frame_to_map()
            if frame is not None:
                self._map(t, frame)
        if (
            self.goal is not None
            and self.state is not None
            and t >= self.next_plan - 1e-9
            and self.planner.idle(t)
        ):
            self.next_plan = t + 1.0 / s.replan_hz
            self._plan(t)

    def run(self) -> FlightTrace:
        """Connect, arm and take off as the demo does, send the goal once airborne, fly until
        the goal is reached (within goal_tolerance_m) or timeout_s passes."""
        s, vehicle = self.settings, self.vehicle
        vehicle.wait_connected(TICK_S)
        for action, kwargs in (("set_mode", {"mode": "GUIDED"}), ("arm", {})):
            vehicle.command(self._command(action, **kwargs), TICK_S)
        self.t0 = vehicle.time_s
        vehicle.command(self._command("takeoff", altitude_m=s.takeoff_altitude_m), TICK_S)
        self.next_gateway = self.next_camera = vehicle.time_s
        goal = np.asarray(self.goal_position, dtype=np.float64)
        record_every = max(1, round(0.02 / TICK_S))
        tick = 0
        while True:
            t = vehicle.time_s
            self._tick(t)
            if tick % record_every == 0:
                q = vehicle.copter.quad
                self.trace.truth.append((t - self.t0, *q.position, *q.velocity))
            tick += 1
            state = self.state
            if self.goal is None:
                climbed = state is not None and state.pose.position[2] > s.takeoff_altitude_m - 0.2
                if climbed:
                    self.goal = Goal(
                        stamp_ns=_ns(t),
                        goal_id=1,
                        position=self.goal_position,
                        tolerance_m=s.goal_tolerance_m,
                    )
                    self.trace.goal_t = t - self.t0
                    self.on_message("planner/goal", self.goal, _ns(t))
                elif t - self.t0 > 30.0:
                    raise RuntimeError("the vehicle did not climb to its takeoff altitude in 30 s")
            elif state is not None:
                gap = float(np.linalg.norm(np.asarray(state.pose.position) - goal))
                if gap <= s.goal_tolerance_m:
                    self.trace.reached_t = t - self.t0
                    break
                if t - self.t0 - self.trace.goal_t > s.timeout_s:
                    break
            vehicle.step(TICK_S)
        self.trace.end_t = vehicle.time_s - self.t0
        return self.trace

    def _command(self, action: str, **kwargs) -> VehicleCommand:
        return VehicleCommand(
            stamp_ns=_ns(self.vehicle.time_s),
            command_id=1,
            action=action,
            source="eval",
            **kwargs,
        )
