"""Key expressions of the trustnav bus, each bound to its message type.

A key is ``trustnav/<namespace>/<stream>``; a namespace is one vehicle. Services get keys from the
Topic constants here (``keys.CAMERA_RGBD.at("uav1")``) and never write a key string by hand.
"""

import re
from dataclasses import dataclass
from typing import Generic, TypeVar

from trustnav_schemas.messages import (
    CommandResult,
    DistanceQuery,
    DistanceReply,
    EsdfMap,
    Goal,
    Message,
    PlanRequest,
    ReliabilityMap,
    RgbdFrame,
    SafetyEvent,
    ServiceStatus,
    Trajectory,
    VehicleCommand,
    VehicleState,
)

ROOT = "trustnav"
_NAME = re.compile(r"^[A-Za-z0-9_\-]+$")

M = TypeVar("M", bound=Message)


def check_name(kind: str, value: str) -> str:
    """A namespace, service or instance name: letters, digits, '_' and '-' only."""
    if not _NAME.match(value):
        raise ValueError(
            f"{kind} {value!r} must be letters, digits, '_' or '-' (no '/', '*', spaces)"
        )
    return value


@dataclass(frozen=True)
class Key(Generic[M]):
    """One concrete key expression and the message type published on it."""

    expr: str
    type: type[M]
    topic: "Topic[M]"
    namespace: str

    def __str__(self) -> str:
        return self.expr


@dataclass(frozen=True)
class Topic(Generic[M]):
    """A stream every vehicle namespace has: its suffix, message type and delivery class.

    ``sensor`` streams are latest-only and may drop under congestion; the others (commands,
    goals, plans) block rather than drop. ``reply`` is the reply type when the key is also
    served as a queryable.
    """

    stream: str
    type: type[M]
    sensor: bool = False
    reply: type[Message] | None = None
    description: str = ""

    def at(self, namespace: str) -> Key[M]:
        """The key of this stream in a vehicle namespace."""
        check_name("namespace", namespace)
        return Key(f"{ROOT}/{namespace}/{self.stream}", self.type, self, namespace)

    def wildcard(self) -> str:
        """Key expression matching this stream in every namespace."""
        return f"{ROOT}/*/{self.stream}"


CAMERA_RGBD = Topic("camera/rgbd", RgbdFrame, sensor=True, description="camera frames")
RELIABILITY_MAP = Topic(
    "reliability/map", ReliabilityMap, sensor=True, description="reliability maps + features"
)
MAPPING_ESDF = Topic("mapping/esdf", EsdfMap, sensor=True, description="local two-layer ESDF")
MAPPING_QUERY = Topic(
    "mapping/query",
    DistanceQuery,
    reply=DistanceReply,
    description="queryable: distances at points",
)
PLANNER_GOAL = Topic("planner/goal", Goal, description="navigation goal")
PLANNER_TRAJECTORY = Topic("planner/trajectory", Trajectory, description="chosen plan + candidates")
PLANNER_PLAN = Topic(
    "planner/plan", PlanRequest, reply=Trajectory, description="queryable: one-shot plan"
)
VEHICLE_STATE = Topic(
    "vehicle/state", VehicleState, sensor=True, description="vehicle state (ENU/FLU)"
)
VEHICLE_COMMAND = Topic(
    "vehicle/command",
    VehicleCommand,
    reply=CommandResult,
    description="vehicle commands (also a queryable)",
)
VEHICLE_COMMAND_RESULT = Topic(
    "vehicle/command_result", CommandResult, description="command outcomes"
)
VEHICLE_SAFETY = Topic("vehicle/safety", SafetyEvent, description="safety supervisor decisions")

#: Every per-namespace stream, by suffix.
TOPICS: dict[str, Topic] = {
    t.stream: t
    for t in (
        CAMERA_RGBD,
        RELIABILITY_MAP,
        MAPPING_ESDF,
        MAPPING_QUERY,
        PLANNER_GOAL,
        PLANNER_TRAJECTORY,
        PLANNER_PLAN,
        VEHICLE_STATE,
        VEHICLE_COMMAND,
        VEHICLE_COMMAND_RESULT,
        VEHICLE_SAFETY,
    )
}

STATUS_STREAM = "status"
HEALTH_STREAM = "health"


def status_key(namespace: str, service: str, instance: str) -> Key[ServiceStatus]:
    """Where a service instance publishes its ServiceStatus for one namespace."""
    for kind, value in (("namespace", namespace), ("service", service), ("instance", instance)):
        check_name(kind, value)
    topic = Topic(f"{STATUS_STREAM}/{service}/{instance}", ServiceStatus)
    return Key(f"{ROOT}/{namespace}/{topic.stream}", ServiceStatus, topic, namespace)


def health_token(namespace: str, service: str, instance: str) -> str:
    """Liveliness token of a service instance in one namespace."""
    for kind, value in (("namespace", namespace), ("service", service), ("instance", instance)):
        check_name(kind, value)
    return f"{ROOT}/{namespace}/{HEALTH_STREAM}/{service}/{instance}"


def parse_health_token(expr: str) -> tuple[str, str, str] | None:
    """(namespace, service, instance) of a liveliness token key, or None if it is not one."""
    parts = expr.split("/")
    if len(parts) == 5 and parts[0] == ROOT and parts[2] == HEALTH_STREAM:
        return parts[1], parts[3], parts[4]
    return None


def resolve(expr: str) -> Key:
    """The Key (and so the message type) of a concrete key expression; ValueError if unknown."""
    parts = expr.strip("/").split("/")
    if len(parts) < 3 or parts[0] != ROOT:
        raise ValueError(f"{expr!r} is not a trustnav key (expected {ROOT}/<namespace>/<stream>)")
    namespace, stream = parts[1], "/".join(parts[2:])
    if stream in TOPICS:
        return TOPICS[stream].at(namespace)
    if parts[2] == STATUS_STREAM and len(parts) == 5:
        return status_key(namespace, parts[3], parts[4])
    known = ", ".join(sorted(TOPICS))
    raise ValueError(
        f"unknown stream {stream!r} in {expr!r}; known streams: {known}, status/<service>/<instance>"
    )
