"""Every message that crosses the trustnav bus, with unit, frame and meaning on each field.

Each type has a ``schema_name`` and a ``schema_version``; a change that breaks old readers bumps
the version and old versions are translated explicitly in the codec, never changed silently.
Arrays decoded from the bus are read-only views of the payload: copy before writing into them.
"""

from typing import Annotated, Any, ClassVar, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from trustnav_schemas.arrays import Array
from trustnav_schemas.geometry import Intrinsics, Pose, Vector3, quaternion_from_yaw

StampNs = Annotated[int, Field(ge=0, description="[ns] time since the Unix epoch")]

#: schema_name -> message class, filled as classes are defined.
MESSAGE_TYPES: dict[str, type["Message"]] = {}


class Message(BaseModel):
    """Base of every bus message: pydantic-validated, with a name and a version."""

    model_config = ConfigDict(
        extra="forbid",
        arbitrary_types_allowed=True,
        ser_json_inf_nan="constants",
        validate_default=True,
    )

    schema_name: ClassVar[str]
    schema_version: ClassVar[int]

    stamp_ns: StampNs

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if "schema_name" in cls.__dict__:
            if cls.schema_name in MESSAGE_TYPES:
                raise TypeError(f"duplicate message schema name {cls.schema_name!r}")
            MESSAGE_TYPES[cls.schema_name] = cls

    @classmethod
    def example(cls) -> "Message":
        """A small valid instance, for `trustnav pub --example` and round-trip tests."""
        raise NotImplementedError(f"{cls.__name__} has no example")


# ---------------------------------------------------------------------------------------------
# Perception


class RgbdFrame(Message):
    """One registered colour + depth image from a camera, with its pose at capture."""

    schema_name: ClassVar[str] = "trustnav.RgbdFrame"
    schema_version: ClassVar[int] = 1

    camera: str = Field(min_length=1, description="camera name, e.g. 'd455_front'")
    frame_id: int = Field(ge=0, description="index of this frame, increasing per camera source")
    rgb: Annotated[np.ndarray, Array(["uint8"], [None, None, 3])] = Field(
        description="colour image (H, W, 3), RGB order, row 0 at the top"
    )
    depth: Annotated[np.ndarray, Array(["float32", "uint16"], [None, None])] = Field(
        description="depth along the optical axis (z), (H, W) registered to rgb: float32 metres with "
        "NaN = invalid, or uint16 in units of depth_scale_m with 0 = invalid"
    )
    depth_scale_m: float = Field(
        default=1.0,
        gt=0,
        allow_inf_nan=False,
        description="[m] per uint16 depth unit; 1.0 for float32",
    )
    intrinsics: Intrinsics = Field(description="pinhole intrinsics of rgb and depth")
    T_world_camera: Pose = Field(description="camera optical frame in the world (ENU) at capture")

    @model_validator(mode="after")
    def _shapes_agree(self) -> "RgbdFrame":
        h, w = self.rgb.shape[:2]
        if self.depth.shape != (h, w):
            raise ValueError(f"depth shape {self.depth.shape} differs from rgb shape {(h, w)}")
        if (self.intrinsics.width, self.intrinsics.height) != (w, h):
            raise ValueError(
                f"intrinsics are for {self.intrinsics.width}x{self.intrinsics.height}, image is {w}x{h}"
            )
        if self.depth.dtype == np.float32 and self.depth_scale_m != 1.0:
            raise ValueError("depth_scale_m must be 1.0 for float32 depth in metres")
        return self

    def depth_m(self) -> np.ndarray:
        """Depth as float32 metres with NaN for invalid pixels (a new array when uint16)."""
        if self.depth.dtype == np.float32:
            return self.depth
        metres = self.depth.astype(np.float32) * np.float32(self.depth_scale_m)
        metres[self.depth == 0] = np.nan
        return metres

    @classmethod
    def example(cls, width: int = 8, height: int = 6) -> "RgbdFrame":
        rng = np.random.default_rng(0)
        return cls(
            stamp_ns=1_700_000_000_000_000_000,
            camera="d455_front",
            frame_id=0,
            rgb=rng.integers(0, 255, (height, width, 3), dtype=np.uint8),
            depth=np.full((height, width), 2.5, dtype=np.float32),
            intrinsics=Intrinsics(
                width=width,
                height=height,
                fx=width * 0.55,
                fy=width * 0.55,
                cx=(width - 1) / 2,
                cy=(height - 1) / 2,
            ),
            T_world_camera=Pose(position=(0.0, 0.0, 1.2), orientation=(0.5, -0.5, 0.5, -0.5)),
        )


class ReliabilityMap(Message):
    """Per-pixel perceptual reliability of one RgbdFrame, plus the student's features for the planner."""

    schema_name: ClassVar[str] = "trustnav.ReliabilityMap"
    #: 2 adds the source frame's camera geometry (intrinsics, T_world_camera); a version-1 map
    #: decodes as version 2 without it (codec.UPGRADES).
    schema_version: ClassVar[int] = 2

    camera: str = Field(min_length=1, description="camera name of the source frame")
    source_frame_id: int = Field(ge=0, description="frame_id of the RgbdFrame this map is for")
    source_stamp_ns: StampNs = Field(description="[ns] stamp_ns of that RgbdFrame (capture time)")
    reliability: Annotated[np.ndarray, Array(["uint8"], [None, None])] = Field(
        description="M in [0, 1] quantised to 0..255, (H, W) at the source frame's resolution; "
        "low = do not trust this pixel"
    )
    image_tokens: Annotated[np.ndarray, Array(["float16"], [None, None])] = Field(
        description="F_I: the student's bottleneck features (N_I, C_I), row-major over image_token_grid"
    )
    image_token_grid: tuple[int, int] = Field(
        description="(rows, cols) of image_tokens; rows*cols = N_I"
    )
    reliability_tokens: Annotated[np.ndarray, Array(["float16"], [None, None])] = Field(
        description="F_S: reliability patch tokens (N_S, C_S), see concepts.reliability_patch_tokens"
    )
    reliability_token_grid: tuple[int, int] = Field(
        description="(rows, cols) of reliability_tokens"
    )
    model_id: str = Field(min_length=1, description="identifier of the model that produced the map")
    latency_ms: float = Field(
        default=0.0, ge=0, description="[ms] from frame receipt to publication"
    )
    intrinsics: Intrinsics | None = Field(
        default=None,
        description="pinhole intrinsics of the source frame (at the map's resolution); with "
        "T_world_camera it lets a consumer look up the reliability of any world point in view",
    )
    T_world_camera: Pose | None = Field(
        default=None,
        description="camera optical frame in the world (ENU) at the source frame's capture",
    )

    @model_validator(mode="after")
    def _geometry_fits(self) -> "ReliabilityMap":
        if (self.intrinsics is None) != (self.T_world_camera is None):
            raise ValueError("intrinsics and T_world_camera must be given together")
        h, w = self.reliability.shape
        if self.intrinsics is not None and (self.intrinsics.width, self.intrinsics.height) != (
            w,
            h,
        ):
            raise ValueError(
                f"intrinsics are for {self.intrinsics.width}x{self.intrinsics.height} px, "
                f"the reliability map is {w}x{h}"
            )
        return self

    @model_validator(mode="after")
    def _tokens_match_grids(self) -> "ReliabilityMap":
        for name, grid in (
            ("image_tokens", self.image_token_grid),
            ("reliability_tokens", self.reliability_token_grid),
        ):
            tokens = getattr(self, name)
            if tokens.shape[0] != grid[0] * grid[1]:
                raise ValueError(
                    f"{name} has {tokens.shape[0]} tokens, grid {grid} needs {grid[0] * grid[1]}"
                )
        return self

    def as_float(self) -> np.ndarray:
        """M as float32 in [0, 1], (H, W)."""
        return self.reliability.astype(np.float32) * np.float32(1.0 / 255.0)

    @classmethod
    def example(cls) -> "ReliabilityMap":
        return cls(
            stamp_ns=1_700_000_000_050_000_000,
            camera="d455_front",
            source_frame_id=0,
            source_stamp_ns=1_700_000_000_000_000_000,
            reliability=np.full((6, 8), 230, dtype=np.uint8),
            image_tokens=np.zeros((2, 4), dtype=np.float16),
            image_token_grid=(1, 2),
            reliability_tokens=np.ones((2, 4), dtype=np.float16),
            reliability_token_grid=(1, 2),
            model_id="example",
            intrinsics=Intrinsics(width=8, height=6, fx=6.0, fy=6.0, cx=3.5, cy=2.5),
            # The optical frame (x right, y down, z ahead) of a camera 1.2 m up, facing world +x.
            T_world_camera=Pose(position=(0.0, 0.0, 1.2), orientation=(0.5, -0.5, 0.5, -0.5)),
        )


class EsdfMap(Message):
    """Local two-layer Euclidean signed distance field around the vehicle, world-aligned.

    Voxel (ix, iy, iz) has its centre at origin + resolution_m * (ix, iy, iz) in the world frame.
    """

    schema_name: ClassVar[str] = "trustnav.EsdfMap"
    schema_version: ClassVar[int] = 1

    source_frame_id: int = Field(ge=0, description="frame_id of the newest RgbdFrame integrated")
    origin: Vector3 = Field(description="[m] world (ENU) position of the centre of voxel (0, 0, 0)")
    resolution_m: float = Field(gt=0, allow_inf_nan=False, description="[m] voxel edge length")
    truncation_m: float = Field(
        gt=0, allow_inf_nan=False, description="[m] distances are clipped to ±this"
    )
    hard: Annotated[np.ndarray, Array(["float16", "float32"], [None, None, None])] = Field(
        description="[m] signed distance to hard obstacles (depth points + virtual obstacles of "
        "pixels with M <= tau_h), (nx, ny, nz), negative inside"
    )
    soft: Annotated[np.ndarray, Array(["float16", "float32"], [None, None, None])] = Field(
        description="[m] signed distance to the soft layer (pixels with tau_h < M <= tau_s), (nx, ny, nz)"
    )
    observed: Annotated[np.ndarray, Array(["uint8"], [None, None, None])] = Field(
        description="1 where the voxel has been observed (free or occupied), 0 unknown, (nx, ny, nz)"
    )
    used_reliability: bool = Field(
        description="False when the newest frame was integrated depth-only"
    )

    @model_validator(mode="after")
    def _layers_agree(self) -> "EsdfMap":
        if not (self.hard.shape == self.soft.shape == self.observed.shape):
            raise ValueError(
                f"layer shapes differ: hard {self.hard.shape}, soft {self.soft.shape}, observed {self.observed.shape}"
            )
        return self

    @classmethod
    def example(cls) -> "EsdfMap":
        hard = np.full((4, 4, 2), 1.0, dtype=np.float16)
        hard[0] = -0.05
        return cls(
            stamp_ns=1_700_000_000_100_000_000,
            source_frame_id=0,
            origin=(-0.15, -0.15, 0.05),
            resolution_m=0.1,
            truncation_m=2.0,
            hard=hard,
            soft=np.full((4, 4, 2), 2.0, dtype=np.float16),
            observed=np.ones((4, 4, 2), dtype=np.uint8),
            used_reliability=True,
        )


# ---------------------------------------------------------------------------------------------
# Vehicle


class LinkHealth(BaseModel):
    """Health of the autopilot link as seen by the gateway."""

    model_config = ConfigDict(extra="forbid")

    connected: bool = Field(description="a vehicle heartbeat arrived within the link timeout")
    heartbeat_age_s: float = Field(
        ge=0, description="[s] since the last vehicle heartbeat (inf: never)"
    )
    messages_received: int = Field(ge=0, description="MAVLink messages parsed since start")
    messages_dropped: int = Field(
        ge=0, description="malformed or lost MAVLink messages since start"
    )


class VehicleState(Message):
    """The vehicle's estimated state, in the stack's frames (world ENU, body FLU)."""

    schema_name: ClassVar[str] = "trustnav.VehicleState"
    schema_version: ClassVar[int] = 1

    pose: Pose = Field(description="body (FLU) frame in the world (ENU)")
    velocity: Vector3 = Field(description="[m/s] linear velocity in the world frame (ENU)")
    angular_velocity: Vector3 = Field(
        default=(0.0, 0.0, 0.0), description="[rad/s] body rates (FLU)"
    )
    mode: str = Field(description="autopilot flight mode by name, e.g. 'GUIDED', 'LAND'")
    armed: bool = Field(description="motors armed")
    landed: bool = Field(default=True, description="on the ground (as the autopilot reports it)")
    link: LinkHealth = Field(description="autopilot link health")
    battery_voltage_v: float | None = Field(
        default=None, ge=0, description="[V] battery voltage, None if unknown"
    )
    battery_remaining: float | None = Field(
        default=None, ge=0, le=1, description="battery charge share [0, 1]"
    )
    supervisor: str = Field(
        default="idle", description="what the gateway's safety supervisor is doing"
    )

    @classmethod
    def example(cls) -> "VehicleState":
        return cls(
            stamp_ns=1_700_000_000_000_000_000,
            pose=Pose(position=(0.0, 0.0, 1.5), orientation=quaternion_from_yaw(0.0)),
            velocity=(0.0, 0.0, 0.0),
            mode="GUIDED",
            armed=True,
            landed=False,
            link=LinkHealth(
                connected=True, heartbeat_age_s=0.2, messages_received=120, messages_dropped=0
            ),
            battery_voltage_v=16.2,
            battery_remaining=0.9,
            supervisor="holding: no plan",
        )


CommandAction = Literal["arm", "disarm", "takeoff", "land", "hold", "set_mode"]


class VehicleCommand(Message):
    """A high-level command for the vehicle gateway."""

    schema_name: ClassVar[str] = "trustnav.VehicleCommand"
    schema_version: ClassVar[int] = 1

    command_id: int = Field(ge=0, description="caller-chosen id echoed in the CommandResult")
    action: CommandAction = Field(description="what to do")
    altitude_m: float | None = Field(
        default=None, gt=0, le=100, description="[m] takeoff altitude above home"
    )
    mode: str | None = Field(
        default=None, description="flight mode name for set_mode, e.g. 'GUIDED'"
    )
    source: str = Field(default="cli", description="who sent it (for the log)")

    @model_validator(mode="after")
    def _arguments_present(self) -> "VehicleCommand":
        if self.action == "takeoff" and self.altitude_m is None:
            raise ValueError("takeoff needs altitude_m")
        if self.action == "set_mode" and not self.mode:
            raise ValueError("set_mode needs mode")
        return self

    @classmethod
    def example(cls) -> "VehicleCommand":
        return cls(
            stamp_ns=1_700_000_000_000_000_000, command_id=1, action="takeoff", altitude_m=1.5
        )


class CommandResult(Message):
    """The outcome of a VehicleCommand, after the autopilot's COMMAND_ACK or a timeout."""

    schema_name: ClassVar[str] = "trustnav.CommandResult"
    schema_version: ClassVar[int] = 1

    command_id: int = Field(ge=0, description="id of the VehicleCommand")
    accepted: bool = Field(description="the autopilot accepted the command")
    result: str = Field(description="MAV_RESULT name, or TIMEOUT / REFUSED (by the gateway)")
    message: str = Field(default="", description="human-readable detail")

    @classmethod
    def example(cls) -> "CommandResult":
        return cls(
            stamp_ns=1_700_000_000_000_000_000,
            command_id=1,
            accepted=True,
            result="MAV_RESULT_ACCEPTED",
        )


class SafetyEvent(Message):
    """One decision of the gateway's safety supervisor."""

    schema_name: ClassVar[str] = "trustnav.SafetyEvent"
    schema_version: ClassVar[int] = 1

    decision: Literal["accept", "reject", "hold", "brake", "resume"] = Field(
        description="what was decided"
    )
    reason: str = Field(description="why, in words")
    trajectory_stamp_ns: int | None = Field(
        default=None, ge=0, description="[ns] stamp of the plan concerned"
    )

    @classmethod
    def example(cls) -> "SafetyEvent":
        return cls(
            stamp_ns=1_700_000_000_000_000_000, decision="hold", reason="plan older than 0.5 s"
        )


# ---------------------------------------------------------------------------------------------
# Planning


class Goal(Message):
    """Where to fly."""

    schema_name: ClassVar[str] = "trustnav.Goal"
    schema_version: ClassVar[int] = 1

    goal_id: int = Field(ge=0, description="id, new per goal; trajectories echo it")
    position: Vector3 = Field(description="[m] goal position in the world frame (ENU)")
    tolerance_m: float = Field(
        default=0.3, gt=0, allow_inf_nan=False, description="[m] reached within this"
    )

    @classmethod
    def example(cls) -> "Goal":
        return cls(stamp_ns=1_700_000_000_000_000_000, goal_id=1, position=(4.0, 1.0, 1.5))


class Trajectory(Message):
    """A planned trajectory in the world frame; waypoint i is at time stamp_ns + i * dt_s."""

    schema_name: ClassVar[str] = "trustnav.Trajectory"
    schema_version: ClassVar[int] = 1

    planner: str = Field(min_length=1, description="planner instance that produced it")
    goal_id: int = Field(ge=0, description="goal this plan flies to")
    dt_s: float = Field(gt=0, allow_inf_nan=False, description="[s] time between waypoints")
    waypoints: Annotated[np.ndarray, Array(["float32", "float64"], [None, 3], finite=True)] = Field(
        description="[m] chosen trajectory (H, 3), world frame (ENU)"
    )
    velocities: (
        Annotated[np.ndarray, Array(["float32", "float64"], [None, 3], finite=True)] | None
    ) = Field(
        default=None,
        description="[m/s] velocity at each waypoint (H, 3), world frame; None: differentiate",
    )
    candidates: (
        Annotated[np.ndarray, Array(["float32", "float64"], [None, None, 3], finite=True)] | None
    ) = Field(default=None, description="[m] all sampled candidates (K, H, 3), world frame")
    candidate_costs: Annotated[np.ndarray, Array(["float32", "float64"], [None])] | None = Field(
        default=None,
        description="what each candidate was ranked by (K,): its guidance cost C plus the "
        "planner's choice terms (cost_terms['score'] for the chosen one); inf = infeasible",
    )
    chosen: int = Field(default=0, ge=0, description="index of the chosen candidate")
    cost_terms: dict[str, float] = Field(
        default_factory=dict, description="cost terms of the chosen candidate"
    )
    inputs: dict[str, int] = Field(
        default_factory=dict, description="[ns] stamp of each input used, by name"
    )
    latency_ms: float = Field(default=0.0, ge=0, description="[ms] planning time")
    degraded: bool = Field(
        default=False, description="planned with stale or missing inputs (see warnings)"
    )
    warnings: list[str] = Field(
        default_factory=list, description="what was stale, missing or clipped"
    )

    @model_validator(mode="after")
    def _shapes_agree(self) -> "Trajectory":
        horizon = self.waypoints.shape[0]
        if horizon < 2:
            raise ValueError(f"a trajectory needs at least 2 waypoints, got {horizon}")
        if self.velocities is not None and self.velocities.shape != self.waypoints.shape:
            raise ValueError(
                f"velocities shape {self.velocities.shape} differs from waypoints {self.waypoints.shape}"
            )
        if self.candidates is not None:
            if self.candidates.shape[1] != horizon:
                raise ValueError(
                    f"candidates have horizon {self.candidates.shape[1]}, waypoints {horizon}"
                )
            if (
                self.candidate_costs is None
                or self.candidate_costs.shape[0] != self.candidates.shape[0]
            ):
                raise ValueError("candidate_costs must give one cost per candidate")
            if self.chosen >= self.candidates.shape[0]:
                raise ValueError(
                    f"chosen index {self.chosen} out of {self.candidates.shape[0]} candidates"
                )
        return self

    def duration_s(self) -> float:
        """[s] time from the first to the last waypoint."""
        return (self.waypoints.shape[0] - 1) * self.dt_s

    @classmethod
    def example(cls) -> "Trajectory":
        t = np.linspace(0.0, 1.0, 11, dtype=np.float32)
        waypoints = np.stack([t, np.zeros_like(t), np.full_like(t, 1.5)], axis=1)
        return cls(
            stamp_ns=1_700_000_000_000_000_000,
            planner="planner-example",
            goal_id=1,
            dt_s=0.1,
            waypoints=waypoints,
            candidates=waypoints[None],
            candidate_costs=np.zeros(1, dtype=np.float32),
            inputs={"state": 1_700_000_000_000_000_000},
        )


class PlanRequest(Message):
    """One-shot planning request for the planner's queryable; the reply is a Trajectory."""

    schema_name: ClassVar[str] = "trustnav.PlanRequest"
    schema_version: ClassVar[int] = 1

    state: VehicleState = Field(description="start state")
    goal: Goal = Field(description="where to go")

    @classmethod
    def example(cls) -> "PlanRequest":
        return cls(
            stamp_ns=1_700_000_000_000_000_000, state=VehicleState.example(), goal=Goal.example()
        )


class DistanceQuery(Message):
    """Points at which to look up the mapping service's distance fields."""

    schema_name: ClassVar[str] = "trustnav.DistanceQuery"
    schema_version: ClassVar[int] = 1

    points: Annotated[np.ndarray, Array(["float32", "float64"], [None, 3], finite=True)] = Field(
        description="[m] query points (N, 3), world frame (ENU)"
    )

    @classmethod
    def example(cls) -> "DistanceQuery":
        return cls(stamp_ns=1_700_000_000_000_000_000, points=np.zeros((2, 3), dtype=np.float32))


class DistanceReply(Message):
    """Signed distances and gradients of both ESDF layers at the queried points."""

    schema_name: ClassVar[str] = "trustnav.DistanceReply"
    schema_version: ClassVar[int] = 1

    map_stamp_ns: StampNs = Field(description="[ns] stamp of the EsdfMap used")
    hard: Annotated[np.ndarray, Array(["float32"], [None])] = Field(
        description="[m] hard-layer distance (N,); NaN outside the map"
    )
    soft: Annotated[np.ndarray, Array(["float32"], [None])] = Field(
        description="[m] soft-layer distance (N,); NaN outside the map"
    )
    hard_gradient: Annotated[np.ndarray, Array(["float32"], [None, 3])] = Field(
        description="d(hard)/d(point), (N, 3), world frame"
    )
    soft_gradient: Annotated[np.ndarray, Array(["float32"], [None, 3])] = Field(
        description="d(soft)/d(point), (N, 3), world frame"
    )

    @classmethod
    def example(cls) -> "DistanceReply":
        return cls(
            stamp_ns=1_700_000_000_000_000_000,
            map_stamp_ns=1_700_000_000_000_000_000,
            hard=np.ones(2, dtype=np.float32),
            soft=np.ones(2, dtype=np.float32),
            hard_gradient=np.zeros((2, 3), dtype=np.float32),
            soft_gradient=np.zeros((2, 3), dtype=np.float32),
        )


# ---------------------------------------------------------------------------------------------
# Operations


class StreamStats(BaseModel):
    """Traffic of one key at one service instance."""

    model_config = ConfigDict(extra="forbid")

    direction: Literal["in", "out"] = Field(description="subscribed (in) or published (out)")
    count: int = Field(ge=0, description="messages since start")
    rate_hz: float = Field(ge=0, description="[Hz] over the last status period")
    decode_errors: int = Field(default=0, ge=0, description="payloads that failed to decode")
    dropped: int = Field(
        default=0, ge=0, description="messages replaced by a newer one before use (latest-only)"
    )
    out_of_order: int = Field(
        default=0, ge=0, description="messages older than the last one used, dropped"
    )


class LatencyStats(BaseModel):
    """Distribution of one timed quantity over the last status period."""

    model_config = ConfigDict(extra="forbid")

    p50: float = Field(description="[ms] median")
    p95: float = Field(description="[ms] 95th percentile")
    max: float = Field(description="[ms] maximum")
    n: int = Field(ge=0, description="samples")


class ServiceStatus(Message):
    """Periodic health report of one service instance."""

    schema_name: ClassVar[str] = "trustnav.ServiceStatus"
    schema_version: ClassVar[int] = 1

    service: str = Field(description="service name, e.g. 'mapping'")
    instance: str = Field(description="instance id, unique among running instances")
    namespaces: list[str] = Field(description="vehicle namespaces served")
    uptime_s: float = Field(ge=0, description="[s] since the instance started")
    state: Literal["ok", "degraded", "error"] = Field(description="overall health")
    streams: dict[str, StreamStats] = Field(default_factory=dict, description="per key expression")
    latencies_ms: dict[str, LatencyStats] = Field(
        default_factory=dict, description="timed stages by name"
    )
    counters: dict[str, int] = Field(default_factory=dict, description="service-specific counters")
    notes: dict[str, str] = Field(
        default_factory=dict, description="service-specific facts (model id, mode…)"
    )
    last_error: str | None = Field(default=None, description="the most recent error, in words")

    @classmethod
    def example(cls) -> "ServiceStatus":
        return cls(
            stamp_ns=1_700_000_000_000_000_000,
            service="example",
            instance="host-1",
            namespaces=["uav1"],
            uptime_s=1.0,
            state="ok",
            streams={
                "trustnav/uav1/camera/rgbd": StreamStats(direction="in", count=15, rate_hz=15.0)
            },
            latencies_ms={"update": LatencyStats(p50=5.0, p95=7.0, max=9.0, n=15)},
        )
