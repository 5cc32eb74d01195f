"""The classical baselines' planner: the expert's minimum-cost search on what the map shows.

The same search and vehicle model that made the training data (trustnav_sim.expert), here on the
room's known faces plus the occupied voxels of the ESDF the flight's mapping publishes, replanned
at the planner's rate towards a sub-goal clipped like the diffusion planner's. Unobserved space
counts as free, as it does for any planner that trusts its map.
"""

from __future__ import annotations

import time

import numpy as np

from trustnav_planner.plan import PlannerConfig
from trustnav_schemas.messages import EsdfMap, Goal, Trajectory, VehicleState
from trustnav_sim.expert import ExpertConfig, ExpertFailure, ExpertPlanner
from trustnav_sim.scene import Scene
from trustnav_sim.truth import TrueDistanceField


def occupied_points(esdf: EsdfMap) -> np.ndarray:
    """World centres (N, 3) [m] of the hard layer's occupied voxels (signed distance <= 0)."""
    idx = np.argwhere(np.asarray(esdf.hard, dtype=np.float32) <= 0.0)
    return np.asarray(esdf.origin, dtype=np.float64) + idx * esdf.resolution_m


class SearchPlanner:
    """(state, goal, ESDF) -> Trajectory by the expert's search; a hold at the vehicle's position
    (degraded) where the search finds no way."""

    def __init__(
        self,
        scene: Scene,
        horizon: int,
        dt_s: float,
        config: PlannerConfig,
        planner_id: str = "search",
    ) -> None:
        room = TrueDistanceField(scene.model_copy(update={"boxes": []}))
        self.expert = ExpertPlanner(room, ExpertConfig(horizon=horizon, dt_s=dt_s))
        self.horizon = horizon
        self.dt_s = dt_s
        self.max_subgoal_m = config.max_subgoal_m
        self.planner_id = planner_id

    def plan(
        self, state: VehicleState, goal: Goal, esdf: EsdfMap | None, now_ns: int
    ) -> Trajectory:
        started = time.perf_counter()
        start = np.asarray(state.pose.position, dtype=np.float64)
        target = np.asarray(goal.position, dtype=np.float64)
        distance = float(np.linalg.norm(target - start))
        if distance > self.max_subgoal_m:
            target = start + (target - start) * (self.max_subgoal_m / distance)
        obstacles = occupied_points(esdf) if esdf is not None else None
        result = self.expert.plan(
            start, state.pose.yaw(), np.asarray(state.velocity, dtype=np.float64), target, obstacles
        )
        warnings: list[str] = []
        if isinstance(result, ExpertFailure):
            waypoints = np.repeat(start[None], self.horizon, axis=0)
            velocities = np.zeros_like(waypoints)
            warnings.append(f"search found no way ({result.reason}: {result.detail}): holding")
        else:
            waypoints, velocities = result.waypoints, result.velocities
        return Trajectory(
            stamp_ns=state.stamp_ns,
            planner=self.planner_id,
            goal_id=goal.goal_id,
            dt_s=self.dt_s,
            waypoints=np.asarray(waypoints, dtype=np.float32),
            velocities=np.asarray(velocities, dtype=np.float32),
            inputs={"state": state.stamp_ns, "goal": goal.stamp_ns}
            | ({"esdf": esdf.stamp_ns} if esdf is not None else {}),
            latency_ms=(time.perf_counter() - started) * 1e3,
            degraded=bool(warnings),
            warnings=warnings,
        )
