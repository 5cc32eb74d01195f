"""The planner service: planner/goal, vehicle/state, mapping/esdf and reliability/map in;
planner/trajectory out at the replan rate and on each new goal; planner/plan answers one-shot plans.

A thin zenoh adapter on plan.Planner. With active_standby, instances side by side in a namespace
elect one to publish trajectories (the others keep answering planner/plan).
"""

from __future__ import annotations

import logging
import threading
import time
from pathlib import Path

from pydantic import Field, field_validator
from pydantic_settings import SettingsConfigDict

from trustnav_bus import Node, ServiceSettings
from trustnav_planner.checkpoint import load_checkpoint
from trustnav_planner.plan import Planner, PlannerConfig, PlanningError
from trustnav_schemas import keys
from trustnav_schemas.messages import PlanRequest, Trajectory

logger = logging.getLogger(__name__)

SERVICE = "planner"
#: Where a shipped checkpoint lives inside the package.
DEFAULT_CHECKPOINT = Path(__file__).parent / "checkpoints" / "ego"


class PlannerSettings(ServiceSettings):
    """Settings of `trustnav service planner`. Environment: TRUSTNAV_PLANNER_<FIELD>."""

    model_config = SettingsConfigDict(
        env_prefix="TRUSTNAV_PLANNER_", extra="forbid", env_nested_delimiter="__"
    )

    checkpoint: Path = Field(default=DEFAULT_CHECKPOINT, description="planner checkpoint directory")
    replan_hz: float = Field(default=5.0, gt=0, le=100, description="[Hz] replanning rate per goal")
    active_standby: bool = Field(
        default=True,
        description="only the elected instance of a namespace publishes planner/trajectory",
    )
    planner: PlannerConfig = Field(
        default_factory=lambda: PlannerConfig(route_subgoals=True),
        description="the planning core (route sub-goals on: the service plans on the fused map)",
    )

    @field_validator("checkpoint")
    @classmethod
    def _check_checkpoint(cls, value: Path) -> Path:
        if not (value / "model_card.json").is_file():
            raise ValueError(
                f"no planner checkpoint at {value} (model_card.json missing): train one with "
                "`trustnav train planner` or pass --checkpoint"
            )
        return value


class NamespaceLoop:
    """Inputs, replanning and publication for one vehicle namespace."""

    def __init__(
        self,
        node: Node,
        namespace: str,
        planner: Planner,
        lock: threading.Lock,
        settings: PlannerSettings,
    ):
        self.node = node
        self.namespace = namespace
        self.planner = planner
        self.lock = lock
        self.period_s = 1.0 / settings.replan_hz
        self.goals = node.subscribe_latest(keys.PLANNER_GOAL.at(namespace))
        self.states = node.subscribe_latest(keys.VEHICLE_STATE.at(namespace))
        self.maps = node.subscribe_latest(keys.MAPPING_ESDF.at(namespace))
        self.reliabilities = node.subscribe_latest(keys.RELIABILITY_MAP.at(namespace))
        self.publisher = node.publisher(keys.PLANNER_TRAJECTORY.at(namespace))
        self.leadership = node.leadership(namespace) if settings.active_standby else None
        node.queryable(keys.PLANNER_PLAN.at(namespace), self.answer)
        self.goal = self.state = self.esdf = self.reliability = None
        self.previous: Trajectory | None = None
        self.next_plan = 0.0  # time.monotonic() of the next replan

    def poll(self) -> None:
        """Take the newest message of every input (non-blocking); a new goal replans at once."""
        goal = self.goals.get(timeout=0)
        if goal is not None and (self.goal is None or goal.goal_id != self.goal.goal_id):
            logger.info("%s: new goal %d at %s", self.namespace, goal.goal_id, goal.position)
            self.previous = None
            self.next_plan = 0.0
        self.goal = goal or self.goal
        self.state = self.states.get(timeout=0) or self.state
        self.esdf = self.maps.get(timeout=0) or self.esdf
        self.reliability = self.reliabilities.get(timeout=0) or self.reliability

    def tick(self) -> None:
        now = time.monotonic()
        if now < self.next_plan:
            return
        self.next_plan = now + self.period_s
        if self.goal is None or self.state is None:
            missing = [
                n
                for n, v in (("planner/goal", self.goal), ("vehicle/state", self.state))
                if v is None
            ]
            self.node.stats.note(f"{self.namespace}.waiting", ", ".join(missing))
            return
        if self.leadership is not None and not self.leadership.is_leader():
            self.node.stats.note(
                f"{self.namespace}.role", f"standby (active: {self.leadership.leader()})"
            )
            return
        self.node.stats.note(f"{self.namespace}.role", "active")
        self.node.stats.note(f"{self.namespace}.waiting", "")
        trajectory = self._plan(self.state, self.goal, self.previous)
        if trajectory is not None:
            self.publisher.put(trajectory)
            self.previous = trajectory

    def answer(self, request: PlanRequest) -> Trajectory:
        """One-shot plan for the queryable: the request's state and goal, this namespace's maps."""
        trajectory = self._plan(request.state, request.goal, None)
        if trajectory is None:
            raise PlanningError(self.node.stats.last_error or "planning failed")
        return trajectory

    def _plan(self, state, goal, previous: Trajectory | None) -> Trajectory | None:
        try:
            with self.lock:  # one sampler (stateful scheduler) shared by the loop and the queryable
                trajectory = self.planner.plan(
                    state, goal, self.esdf, self.reliability, previous=previous
                )
        except PlanningError as error:
            self.node.report_error(f"{self.namespace}.plan", str(error))
            return None
        stats = self.node.stats
        stats.count("plans")
        stats.latency("plan_ms").observe(trajectory.latency_ms)
        if trajectory.degraded:
            stats.count("degraded_plans")
            stats.note(f"{self.namespace}.degraded", "; ".join(trajectory.warnings))
        else:
            stats.note(f"{self.namespace}.degraded", "")
        return trajectory


def run(settings: PlannerSettings) -> None:
    """Serve until SIGINT/SIGTERM; CheckpointError (before joining the bus) when the checkpoint
    cannot be loaded."""
    checkpoint = load_checkpoint(settings.checkpoint)
    planner = Planner(checkpoint, settings.planner, planner_id=f"{SERVICE}-{settings.bus.instance}")
    lock = threading.Lock()
    with Node(SERVICE, settings.bus) as node:
        node.stats.note("model", checkpoint.model_id)
        node.stats.note("representation", checkpoint.normalizer.representation)
        loops = [NamespaceLoop(node, ns, planner, lock, settings) for ns in node.namespaces]
        while node.running:
            degraded = False
            for loop in loops:
                loop.poll()
                loop.tick()
                degraded |= loop.previous is not None and loop.previous.degraded
            node.stats.set_state("degraded" if degraded else None)
            node.wait(0.005)
