"""The mapping service: camera/rgbd + reliability/map + vehicle/state in, mapping/esdf out, and the
mapping/query queryable (distance and gradient at points). A thin zenoh adapter on MappingCore.
"""

from __future__ import annotations

import logging
import math
import threading
import time

import numpy as np
from pydantic import Field
from pydantic_settings import SettingsConfigDict

from trustnav_bus import Node, ServiceSettings
from trustnav_mapping.config import MappingConfig
from trustnav_mapping.core import MappingCore, SingleThreaded
from trustnav_mapping.esdf import LocalEsdf
from trustnav_mapping.inputs import FrameMatcher, Pairing, PoseGate, depth_problem
from trustnav_schemas import keys
from trustnav_schemas.messages import (
    DistanceQuery,
    DistanceReply,
    EsdfMap,
    RgbdFrame,
    VehicleState,
)

log = logging.getLogger(__name__)


class MappingSettings(ServiceSettings):
    """Settings of `trustnav service mapping`. Environment: TRUSTNAV_MAPPING_<FIELD>."""

    model_config = SettingsConfigDict(
        env_prefix="TRUSTNAV_MAPPING_", extra="forbid", env_nested_delimiter="__"
    )

    mapping: MappingConfig = Field(default_factory=MappingConfig, description="the mapping core")
    reliability_wait_s: float = Field(
        0.3, ge=0.0, le=5.0, description="[s] how long a frame waits for its reliability map"
    )
    reliability_timeout_s: float = Field(
        2.0,
        gt=0.0,
        description="[s] with no reliability map for this long the service maps depth only "
        "(free space cleared by every pixel); before that, a frame whose map is missing only adds "
        "obstacles, so a lost map cannot erase a pane of glass",
    )
    min_valid_depth_fraction: float = Field(
        0.01, ge=0.0, le=1.0, description="frames with fewer valid depth pixels are rejected"
    )
    max_speed_mps: float = Field(10.0, gt=0.0, description="[m/s] faster camera motion is a jump")
    max_rate_rad_s: float = Field(2 * math.pi, gt=0.0, description="[rad/s] faster turns are jumps")
    relocalise_frames: int = Field(
        5, ge=1, description="this many agreeing jumped poses in a row reset the map"
    )
    state_timeout_s: float = Field(
        0.5, gt=0.0, description="[s] older vehicle states are not used to centre the grid"
    )


class NamespaceMapper:
    """Maps one vehicle namespace: its subscriptions, core, publisher and queryable."""

    def __init__(self, node: Node, namespace: str, settings: MappingSettings) -> None:
        self.node = node
        self.namespace = namespace
        self.settings = settings
        self.core = MappingCore(settings.mapping)
        self.gate = self._new_gate()
        self._last_stamp_ns: int | None = None
        self.matcher = FrameMatcher()
        self._state: tuple[VehicleState, float] | None = None
        self._esdf: LocalEsdf | None = None
        self._lock = threading.Lock()
        node.subscribe(
            keys.CAMERA_RGBD.at(namespace), self.matcher.add_frame, queue_size=4, monotonic=True
        )
        node.subscribe(keys.RELIABILITY_MAP.at(namespace), self.matcher.add_map, queue_size=16)
        node.subscribe(keys.VEHICLE_STATE.at(namespace), self._on_state, queue_size=4)
        self.publisher = node.publisher(keys.MAPPING_ESDF.at(namespace))
        node.queryable(keys.MAPPING_QUERY.at(namespace), self.answer)

    def _new_gate(self) -> PoseGate:
        s = self.settings
        return PoseGate(s.max_speed_mps, s.max_rate_rad_s, confirm_frames=s.relocalise_frames)

    def _on_state(self, state: VehicleState) -> None:
        self._state = (state, time.monotonic())

    def _reject(self, what: str, reason: str) -> None:
        self.node.report_error(f"{self.namespace}/{what}", reason)

    def step(self, timeout_s: float) -> bool:
        """Integrate the next frame (the newest one the reliability service has mapped, or after
        the bounded wait the newest one, depth only) and publish the map; waits up to timeout_s
        for a frame. Returns True when a map was published."""
        # Wait for maps only while they come: without a reliability service every frame would
        # otherwise stall for the whole wait.
        flowing = self.matcher.flowing(self.settings.reliability_timeout_s)
        wait_s = self.settings.reliability_wait_s if flowing else 0.0
        pairing = self.matcher.next(wait_s, timeout_s)
        if pairing is None:
            return False
        frame = pairing.frame
        self.node.stats.count("frames_skipped", pairing.skipped)
        self.node.stats.latency("frame_wait_ms").observe(pairing.waited_s * 1e3)
        checked = self._check(frame)
        if checked is None:
            return False
        depth, T = checked
        reliability, clear_free_space = self._reliability_of(pairing, depth.shape, flowing)
        started = time.perf_counter()
        try:
            esdf = self.core.update(
                depth,
                frame.intrinsics.focal_centre(),
                T,
                reliability,
                frame.stamp_ns,
                self._centre(T),
                clear_free_space,
            )
        except ValueError as error:
            self._reject("frame", f"frame {frame.frame_id}: {error}")
            return False
        self._last_stamp_ns = frame.stamp_ns
        self.node.stats.latency("update_ms").observe((time.perf_counter() - started) * 1e3)
        self.node.stats.count("frames_integrated")
        with self._lock:
            self._esdf = esdf
        self.publisher.put(to_message(esdf, frame.frame_id))
        return True

    def _check(self, frame: RgbdFrame) -> tuple[np.ndarray, np.ndarray] | None:
        """(depth [m], T_world_camera 4x4) of a usable frame; None (rejected, counted, logged)
        for too little valid depth or a jumping pose. Resets the map when the source restarted or
        the pose estimate relocalised."""
        depth = frame.depth_m()
        problem = depth_problem(
            depth, self.settings.min_valid_depth_fraction, self.settings.mapping.max_depth_m
        )
        if problem:
            self._reject("depth", f"frame {frame.frame_id}: {problem}")
            return None
        if self._last_stamp_ns is not None and frame.stamp_ns < self._last_stamp_ns:
            # The bus passes a big step back only when the source restarted (a replay looping):
            # the old map's times and poses belong to another run.
            log.warning("%s: camera stamps went back: source restarted, map reset", self.namespace)
            self.node.stats.count("source_restarts")
            self.core.reset()
            self.gate = self._new_gate()
        T = frame.T_world_camera.matrix()
        decision = self.gate.check(T, frame.stamp_ns)
        if not decision.accept:
            self._reject("pose", f"frame {frame.frame_id}: {decision.reason}")
            return None
        if decision.relocalised:
            log.warning("%s: %s: map reset", self.namespace, decision.reason)
            self.node.stats.count("relocalisations")
            self.core.reset()
        return depth, T

    def _reliability_of(
        self, pairing: Pairing, shape: tuple[int, int], flowing: bool
    ) -> tuple[np.ndarray | None, bool]:
        """(reliability uint8 (H, W) or None, clear_free_space) for a paired frame. Without a
        usable map the frame is depth-only; it clears free space only when no maps are flowing
        at all, so one late map cannot let depth erase a pane of glass."""
        match = pairing.reliability
        if match is not None and match.reliability.shape != shape:
            self._reject(
                "reliability",
                f"map for frame {pairing.frame.frame_id} is {match.reliability.shape}, "
                f"depth is {shape}",
            )
            match = None
        if match is not None:
            self.node.stats.note(f"{self.namespace}/mode", "reliability")
            self.node.stats.note(f"{self.namespace}/reliability_model", match.model_id)
            return match.reliability, True
        self.node.stats.count("frames_depth_only")
        self.node.stats.note(
            f"{self.namespace}/mode", "reliability maps late" if flowing else "depth only"
        )
        return None, not flowing

    def _centre(self, T_world_camera: np.ndarray) -> np.ndarray:
        """Where the local grid sits: see grid_centre (a stale state counts as none)."""
        vehicle = None
        if self._state is not None:
            state, received = self._state
            if time.monotonic() - received <= self.settings.state_timeout_s:
                vehicle = state.pose.position
        return grid_centre(T_world_camera, vehicle)

    def answer(self, query: DistanceQuery) -> DistanceReply:
        """Distance and gradient of both layers at the query points, from the newest map."""
        with self._lock:
            esdf = self._esdf
        if esdf is None:
            raise RuntimeError(f"no map yet in namespace {self.namespace}")
        hard, soft, hard_gradient, soft_gradient = esdf.query(query.points)
        return DistanceReply(
            stamp_ns=time.time_ns(),
            map_stamp_ns=esdf.stamp_ns,
            hard=hard,
            soft=soft,
            hard_gradient=hard_gradient,
            soft_gradient=soft_gradient,
        )

    def run(self) -> None:
        while self.node.running:
            try:
                self.step(timeout_s=0.2)
            except Exception as error:  # a bug must not end the mapping of this namespace
                log.exception("%s: mapping step failed", self.namespace)
                self.node.stats.count("step_errors")
                self.node.stats.error(f"{self.namespace}: {type(error).__name__}: {error}")


def grid_centre(T_world_camera: np.ndarray, vehicle_position=None) -> np.ndarray:
    """The centre of the local grid [m]: the vehicle's position from a fresh state when it is
    plausible (within 1 m of the camera), else the camera's."""
    camera = np.asarray(T_world_camera)[:3, 3]
    if vehicle_position is not None:
        position = np.array(vehicle_position, dtype=np.float64)
        if np.linalg.norm(position - camera) < 1.0:
            return position
    return camera


def to_message(esdf: LocalEsdf, source_frame_id: int) -> EsdfMap:
    """The bus form of a local ESDF: float16 layers (distances are clipped to the truncation, where
    float16 still resolves about 1 mm at 2 m), observed as uint8."""
    return EsdfMap(
        stamp_ns=esdf.stamp_ns,
        source_frame_id=source_frame_id,
        origin=tuple(float(v) for v in esdf.origin),
        resolution_m=esdf.resolution_m,
        truncation_m=esdf.truncation_m,
        hard=esdf.hard.astype(np.float16),
        soft=esdf.soft.astype(np.float16),
        observed=esdf.observed.view(np.uint8),
        used_reliability=esdf.used_reliability,
    )


def run(settings: MappingSettings) -> None:
    """Serve every namespace of the settings, one mapping thread each, until stopped."""
    SingleThreaded()
    with Node("mapping", settings.bus) as node:
        mappers = [NamespaceMapper(node, ns, settings) for ns in node.namespaces]
        node.stats.note(
            "grid", f"{settings.mapping.local_shape} @ {settings.mapping.resolution_m} m"
        )
        threads = [
            threading.Thread(target=m.run, name=f"mapping:{m.namespace}", daemon=True)
            for m in mappers
        ]
        for thread in threads:
            thread.start()
        while node.running:
            node.wait(0.5)
        for thread in threads:
            thread.join(timeout=5.0)
