"""The classical baselines' planner: the expert's minimum-cost search on what the map shows.

The same search and vehicle model that made the training data (trustnav_sim.expert), here on the
room's known faces plus the occupied voxels of the ESDF the flight's mapping publishes, replanned
at the planner's rate towards the goal itself (a search sees the whole map: a sub-goal clipped
along the straight line would land inside the wall it must go around). Unobserved space counts as
free, as it does for any planner that trusts its map. A live map crowds what the dataset's expert
never meets: a vehicle that ends up closer to a mapped voxel than the clearance leaves through the
voxels within ESCAPE_M that bring it no closer, and a goal the map crowds is replaced by the
nearest clear voxel.
"""

from __future__ import annotations

import time

import numpy as np

from trustnav_schemas.messages import EsdfMap, Goal, Trajectory, VehicleState
from trustnav_sim.expert import ExpertConfig, ExpertFailure, ExpertPlanner
from trustnav_sim.scene import Scene
from trustnav_sim.truth import TrueDistanceField

#: [m] around the vehicle, voxels a crowded start may leave through (above the expert's 0.35 m
#: clearance, so a vehicle at any distance short of it finds a way out)
ESCAPE_M = 0.5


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
        planner_id: str = "search",
    ) -> None:
        room = TrueDistanceField(scene.model_copy(update={"boxes": []}))
        self.expert = ExpertPlanner(room, ExpertConfig(horizon=horizon, dt_s=dt_s))
        self.horizon = horizon
        self.dt_s = dt_s
        self.planner_id = planner_id

    def plan(
        self, state: VehicleState, goal: Goal, esdf: EsdfMap | None, now_ns: int
    ) -> Trajectory:
        started = time.perf_counter()
        start = np.asarray(state.pose.position, dtype=np.float64)
        target = np.asarray(goal.position, dtype=np.float64)
        obstacles = occupied_points(esdf) if esdf is not None else None
        result = self.expert.plan(
            start,
            state.pose.yaw(),
            np.asarray(state.velocity, dtype=np.float64),
            target,
            obstacles,
            escape_m=ESCAPE_M,
            nearest_free_goal=True,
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
