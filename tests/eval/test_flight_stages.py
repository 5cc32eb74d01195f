"""Each stage of the closed-loop flights (trustnav_eval.flights.stages) against its service: the real
service as its own process on a real zenoh router, fed the same messages, publishes what the stage
gives in this process.

One router and one process per service for the whole module, each service in a namespace of its
own (their outputs are each other's inputs: on one namespace the camera's frames would reach the
reliability and mapping services, the mapping's ESDF the planner). The inputs are real: frames
rendered in the demo hall (trustnav.demo.world.demo_scene(0)) by the simulated camera, their
reliability maps from the shipped student, the ESDFs mapped from them.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from dataclasses import dataclass

import numpy as np
import pytest
from testutil import start_router, stop_process, wait_until

from trustnav.demo.run import OCCUPANCY_CLEARANCE_M, geofences
from trustnav.demo.world import demo_scene
from trustnav_bus import Node
from trustnav_eval.flights import stages
from trustnav_schemas import keys
from trustnav_schemas.geometry import Pose, quaternion_from_yaw
from trustnav_schemas.messages import (
    EsdfMap,
    Goal,
    ReliabilityMap,
    RgbdFrame,
    Trajectory,
    VehicleState,
)
from trustnav_sim.scene import save_scene
from trustnav_sim.sim_camera import SimCamera

NS = {
    "reliability": "rel",
    "mapping": "map",
    "planner": "plan",
    "sim_camera": "cam",
    "vehicle_gateway": "gw",
}
#: [s] between the frames of the flown stretch (the demo's camera runs at 8 Hz)
FRAME_PERIOD_S = 0.125
SCENE = demo_scene(0)
#: the demo's geofences of the hall: the gateway's supervisor, the planner's costs
GATEWAY_FENCE, PLANNER_FENCE = geofences(SCENE.model_dump()["bounds"])
#: the planner's configuration, for the service (TRUSTNAV_PLANNER_PLANNER, as the demo passes it)
#: and the stage alike: the service's default (route sub-goals), a fixed sampling seed
PLANNER_CONFIG = {"route_subgoals": True, "seed": 0, "warm_start": False, **PLANNER_FENCE}


@pytest.fixture(scope="module")
def router_endpoint():
    """One zenoh router (trustnav_bus.router) for the module; conftest's, at module scope."""
    with start_router() as endpoint:
        yield endpoint


@pytest.fixture(scope="module")
def services(router_endpoint, tmp_path_factory):
    """`trustnav service <name>` for the four stages, started together (their start-up overlaps),
    each with the settings the demo gives it and a namespace of its own."""
    root = tmp_path_factory.mktemp("stages")
    scene_path = root / "scene.json"
    save_scene(SCENE, scene_path)
    extra = {
        "sim_camera": ["--scene", str(scene_path), "--rate", "4"],
        "planner": [],
        "reliability": [],
        "mapping": [],
    }
    env = {**os.environ, "TRUSTNAV_PLANNER_PLANNER": json.dumps(PLANNER_CONFIG)}
    processes = {}
    for name, args in extra.items():
        config = root / f"{name}.json"
        bus = {
            "connect": [router_endpoint],
            "namespaces": [NS[name]],
            "instance": f"{name}-stage-test",
            "status_period_s": 0.2,
        }
        config.write_text(json.dumps({"bus": bus}))
        command = [sys.executable, "-m", "trustnav", "service", name, "--config", str(config)]
        processes[name] = subprocess.Popen([*command, *args], env=env)
    yield processes
    for process in processes.values():
        if process.poll() is None:
            process.terminate()
    for process in processes.values():
        stop_process(process)


@pytest.fixture
def node(bus_settings):
    with Node("stage-tester", bus_settings("stage-tester"), handle_signals=False) as node:
        yield node


def _wait_up(node: Node, service: str, timeout: float = 120.0) -> list:
    """The service's statuses (a list that fills as they come), once the first has come."""
    statuses: list = []
    node.subscribe(keys.status_key(NS[service], service, f"{service}-stage-test"), statuses.append)
    assert wait_until(lambda: statuses, timeout=timeout), f"{service} never came up"
    time.sleep(0.5)  # let its subscriptions, and ours, reach the router
    return statuses


def _state(position, yaw: float, stamp_ns: int, velocity=(0.0, 0.0, 0.0)) -> VehicleState:
    return VehicleState.example().model_copy(
        update={
            "stamp_ns": stamp_ns,
            "pose": Pose(position=tuple(position), orientation=quaternion_from_yaw(yaw)),
            "velocity": tuple(velocity),
        }
    )


@dataclass
class Stretch:
    """A short stretch of the demo flight and what the harness stages make of it."""

    states: list[VehicleState]
    frames: list[RgbdFrame]
    maps: list[ReliabilityMap]
    esdfs: list[EsdfMap]
    camera: SimCamera


@pytest.fixture(scope="module")
def stretch() -> Stretch:
    """Three frames 0.15 m apart from the demo's start towards the glass partition (stamped now,
    as the camera would), through the harness's render, infer and map_frame stages, its cores
    built as the flight worker builds them (worker.Worker)."""
    from trustnav_mapping.config import MappingConfig
    from trustnav_mapping.core import MappingCore
    from trustnav_reliability.runtime import ReliabilityPredictor

    camera = SimCamera(SCENE)
    predictor = ReliabilityPredictor.load(None, "onnx", None, None, 1)
    core = MappingCore(MappingConfig())
    start = np.asarray(SCENE.start)
    t0 = time.time_ns()
    states, frames, maps, esdfs = [], [], [], []
    for k in range(3):
        stamp = t0 + round(k * FRAME_PERIOD_S * 1e9)
        state = _state(start + np.array([0.15 * k, 0.0, 0.0]), 0.0, stamp, (1.2, 0.0, 0.0))
        frame = stages.render(camera, state, k, stamp)
        reliability = stages.infer(predictor, frame, stamp + 21_000_000)
        states.append(state)
        frames.append(frame)
        maps.append(reliability)
        esdfs.append(stages.map_frame(core, frame, reliability, state.pose.position))
    return Stretch(states, frames, maps, esdfs, camera)


def _f32(a) -> np.ndarray:
    return np.asarray(a, dtype=np.float32)


def test_reliability_service_publishes_what_infer_gives(services, node, stretch) -> None:
    """The reliability map (uint8) within 1 LSB and the float16 tokens within a float16 step
    of the stage's, the metadata equal, from the same ONNX Runtime backend."""
    statuses = _wait_up(node, "reliability")
    # The service notes its backend once its predictor is up (a first status may come before).
    assert wait_until(lambda: "backend" in statuses[-1].notes, timeout=30)
    assert statuses[-1].notes["backend"] == "onnx on cpu", (
        "the service runs another backend than the harness's ONNX Runtime on the CPU: "
        f"{statuses[-1].notes['backend']}"
    )
    got: list[ReliabilityMap] = []
    node.subscribe(keys.RELIABILITY_MAP.at(NS["reliability"]), got.append)
    camera = node.publisher(keys.CAMERA_RGBD.at(NS["reliability"]))
    for frame, expected in zip(stretch.frames, stretch.maps, strict=True):
        camera.put(frame)
        assert wait_until(
            lambda fid=frame.frame_id: got and got[-1].source_frame_id == fid, timeout=30
        )
        m = got[-1]
        assert m.model_id == expected.model_id and m.camera == expected.camera
        assert m.source_stamp_ns == expected.source_stamp_ns == frame.stamp_ns
        assert m.intrinsics == expected.intrinsics and m.T_world_camera == expected.T_world_camera
        assert m.image_token_grid == expected.image_token_grid
        assert m.reliability_token_grid == expected.reliability_token_grid
        assert m.reliability.shape == expected.reliability.shape == frame.depth.shape
        lsb = np.abs(m.reliability.astype(int) - expected.reliability.astype(int))
        assert lsb.max() <= 1, f"frame {frame.frame_id}: map differs by up to {lsb.max()} LSB"
        for name in ("image_tokens", "reliability_tokens"):
            a, b = getattr(m, name), getattr(expected, name)
            assert a.shape == b.shape and a.dtype == b.dtype == np.float16
            # One float16 step (2^-10 relative; absolute near zero) of rounding either way.
            np.testing.assert_allclose(_f32(a), _f32(b), rtol=2**-10, atol=2**-14, err_msg=name)
    assert services["reliability"].poll() is None


def test_mapping_service_publishes_what_map_frame_gives(services, node, stretch) -> None:
    """Frame by frame (state, reliability map, frame; then its ESDF before the next frame, as
    the service pairs a frame with its map and keeps only the newest frames), the service's ESDF
    equals map_frame's on a fresh MappingCore: every voxel of hard, soft and observed."""
    _wait_up(node, "mapping")
    ns = NS["mapping"]
    got: list[EsdfMap] = []
    node.subscribe(keys.MAPPING_ESDF.at(ns), got.append)
    states = node.publisher(keys.VEHICLE_STATE.at(ns))
    maps = node.publisher(keys.RELIABILITY_MAP.at(ns))
    frames = node.publisher(keys.CAMERA_RGBD.at(ns))
    for state, frame, reliability, expected in zip(
        stretch.states, stretch.frames, stretch.maps, stretch.esdfs, strict=True
    ):
        # The service centres the grid on a state it received within state_timeout_s (0.5 s):
        # sent just before the frame, whatever its stamp.
        states.put(state.model_copy(update={"stamp_ns": time.time_ns()}))
        maps.put(reliability)
        time.sleep(0.1)
        frames.put(frame)
        assert wait_until(
            lambda fid=frame.frame_id: got and got[-1].source_frame_id == fid, timeout=30
        )
        esdf = got[-1]
        assert esdf.used_reliability and expected.used_reliability
        assert esdf.stamp_ns == expected.stamp_ns == frame.stamp_ns
        assert esdf.origin == expected.origin, "the grids are centred differently"
        assert esdf.resolution_m == expected.resolution_m
        assert esdf.truncation_m == expected.truncation_m
        for name in ("hard", "soft", "observed"):
            a, b = getattr(esdf, name), getattr(expected, name)
            assert a.shape == b.shape and a.dtype == b.dtype, name
            np.testing.assert_array_equal(a, b, err_msg=f"frame {frame.frame_id}: {name}")
    assert len(got) == len(stretch.frames)
    assert services["mapping"].poll() is None


def test_planner_service_publishes_what_plan_gives(services, node, stretch) -> None:
    """With the same configuration (fixed sampling seed) and the same state, goal, ESDF and
    reliability map, the service's first trajectory is Planner.plan's: waypoints, velocities,
    every candidate and its cost, the choice."""
    from trustnav_planner.checkpoint import load_checkpoint
    from trustnav_planner.plan import Planner
    from trustnav_planner.service import PlannerSettings

    statuses = _wait_up(node, "planner")
    ns = NS["planner"]
    got: list[Trajectory] = []
    node.subscribe(keys.PLANNER_TRAJECTORY.at(ns), got.append)
    now = time.time_ns()
    # Fresh stamps (the service plans at wall-clock time): no input is stale for it.
    esdf = stretch.esdfs[-1].model_copy(update={"stamp_ns": now})
    reliability = stretch.maps[-1].model_copy(update={"stamp_ns": now})
    node.publisher(keys.MAPPING_ESDF.at(ns)).put(esdf)
    node.publisher(keys.RELIABILITY_MAP.at(ns)).put(reliability)
    time.sleep(0.3)  # both are in before the goal starts the first plan
    state = stretch.states[-1].model_copy(update={"stamp_ns": time.time_ns()})
    goal = Goal(stamp_ns=time.time_ns(), goal_id=1, position=SCENE.goal, tolerance_m=0.4)
    node.publisher(keys.VEHICLE_STATE.at(ns)).put(state)
    node.publisher(keys.PLANNER_GOAL.at(ns)).put(goal)
    assert wait_until(lambda: got, timeout=60), f"no trajectory: {statuses[-1].last_error}"
    served = got[0]

    # The stage: Planner.plan on the same config, parsed as the service parses it.
    settings = PlannerSettings.load(None, planner=PLANNER_CONFIG)
    assert settings.planner.seed == 0 and settings.planner.route_subgoals
    planner = Planner(load_checkpoint(settings.checkpoint), settings.planner, planner_id="stage")
    expected = planner.plan(state, goal, esdf, reliability, now_ns=goal.stamp_ns)

    assert (
        served.inputs
        == expected.inputs
        == {
            "state": state.stamp_ns,
            "goal": goal.stamp_ns,
            "esdf": now,
            "reliability": now,
        }
    )
    assert served.goal_id == expected.goal_id and served.stamp_ns == expected.stamp_ns
    assert served.dt_s == expected.dt_s
    assert served.chosen == expected.chosen
    # Float32 plans through the same ONNX denoiser on one thread each: equal to rounding.
    np.testing.assert_allclose(served.waypoints, expected.waypoints, rtol=0, atol=1e-4)
    np.testing.assert_allclose(served.velocities, expected.velocities, rtol=0, atol=1e-3)
    np.testing.assert_allclose(served.candidates, expected.candidates, rtol=0, atol=1e-4)
    np.testing.assert_allclose(
        served.candidate_costs, expected.candidate_costs, rtol=1e-5, atol=1e-5
    )

    # Only the inputs' ages (the service's clock against the stage's now_ns) may tell them apart.
    def lasting(warnings: list[str]) -> list[str]:
        return [w for w in warnings if " s old (> " not in w]

    assert lasting(served.warnings) == lasting(expected.warnings)
    assert services["planner"].poll() is None


def test_sim_camera_service_publishes_what_render_gives(services, node, stretch) -> None:
    """From a vehicle state on the bus the camera service renders the frame render gives for
    that state: the same pose, every RGB value and every depth reading (NaN where invalid)."""
    _wait_up(node, "sim_camera")
    ns = NS["sim_camera"]
    got: list[RgbdFrame] = []
    node.subscribe(keys.CAMERA_RGBD.at(ns), got.append)
    state = stretch.states[1].model_copy(update={"stamp_ns": time.time_ns()})
    node.publisher(keys.VEHICLE_STATE.at(ns)).put(state)
    assert wait_until(lambda: got, timeout=30), "no frame"
    served = got[0]
    services["sim_camera"].terminate()  # it would render this state at its rate until stopped
    expected = stages.render(stretch.camera, state, served.frame_id, served.stamp_ns)
    np.testing.assert_array_equal(served.T_world_camera.matrix(), expected.T_world_camera.matrix())
    assert served.intrinsics == expected.intrinsics and served.camera == expected.camera
    assert served.depth.dtype == expected.depth.dtype
    np.testing.assert_array_equal(served.rgb, expected.rgb)
    np.testing.assert_array_equal(served.depth, expected.depth)
    # The same state gives the same frame the stretch was mapped from: a real, textured view.
    np.testing.assert_array_equal(expected.rgb, stretch.frames[1].rgb)
    assert np.isfinite(expected.depth).mean() > 0.5


def test_gateway_service_flies_the_harness_controller(bus_settings, monkeypatch) -> None:
    """The gateway service's control cycle runs trustnav_gateway.control.Controller, built from
    the demo's settings as the harness builds its own (worker.Worker.components): the same
    supervisor configuration, heading rule and autopilot target. (tests/gateway fly the service's
    control loop itself.)"""
    from trustnav_gateway.control import Controller
    from trustnav_gateway.service import Gateway, GatewaySettings
    from trustnav_gateway.supervisor import SupervisorConfig

    supervisor = {**GATEWAY_FENCE, "occupancy_clearance_m": OCCUPANCY_CLEARANCE_M}
    monkeypatch.setenv("TRUSTNAV_GATEWAY_SUPERVISOR", json.dumps(supervisor))  # as the demo
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    settings = GatewaySettings.load(None, mavlink=f"udpin:127.0.0.1:{port}")
    harness = Controller(
        SupervisorConfig(
            geofence_min=tuple(GATEWAY_FENCE["geofence_min"]),
            geofence_max=tuple(GATEWAY_FENCE["geofence_max"]),
            occupancy_clearance_m=OCCUPANCY_CLEARANCE_M,
        ),
        True,
        (1, 1),
    )
    ns = NS["vehicle_gateway"]
    with Node(
        "vehicle_gateway", bus_settings("gw-stage-test", namespaces=[ns]), handle_signals=False
    ) as node:
        gateway = Gateway(settings, node)
        try:
            assert type(gateway.controller) is Controller
            assert gateway.supervisor is gateway.controller.supervisor
            assert gateway.controller.supervisor.config == harness.supervisor.config
            assert gateway.controller.yaw_along_path == harness.yaw_along_path
            assert gateway.controller.target == harness.target
        finally:
            gateway.close()
