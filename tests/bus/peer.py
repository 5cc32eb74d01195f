"""A second OS process for the bus tests: `python tests/bus/peer.py ROLE ENDPOINT [ARGS]`.

Roles: publish-goals N, flood-garbage N, serve-plans, hold [SERVICE INSTANCE] (declare a
liveliness token and wait).
Prints "ready" once its declarations are made, then works, then exits.
"""

import sys
import time

import numpy as np

from trustnav_bus import BusSettings, Node
from trustnav_schemas import keys
from trustnav_schemas.messages import Goal, PlanRequest, Trajectory


def main() -> None:
    role, endpoint = sys.argv[1], sys.argv[2]
    # "hold SERVICE INSTANCE" stands in for an instance of another service (leadership tests).
    service, instance = (
        ("peer", f"peer-{role}") if len(sys.argv) < 5 or role != "hold" else sys.argv[3:5]
    )
    settings = BusSettings(connect=[endpoint], instance=instance)
    with Node(service, settings, handle_signals=True) as node:
        if role == "publish-goals":
            publisher = node.publisher(keys.PLANNER_GOAL.at("uav1"))
            print("ready", flush=True)
            node.wait(1.0)
            for i in range(int(sys.argv[3])):
                publisher.put(
                    Goal(stamp_ns=time.time_ns(), goal_id=i, position=(float(i), 0.0, 1.0))
                )
                node.wait(0.01)
        elif role == "flood-garbage":
            key = keys.PLANNER_GOAL.at("uav1").expr
            publisher = node.session.declare_publisher(key)
            print("ready", flush=True)
            node.wait(1.0)
            rng = np.random.default_rng(0)
            for _ in range(int(sys.argv[3])):
                publisher.put(
                    rng.integers(0, 256, int(rng.integers(1, 200)), dtype=np.uint8).tobytes()
                )
            node.wait(0.5)
            node.publisher(keys.PLANNER_GOAL.at("uav1")).put(
                Goal(stamp_ns=time.time_ns(), goal_id=4242, position=(1.0, 2.0, 3.0))
            )
        elif role == "serve-plans":

            def plan(request: PlanRequest) -> Trajectory:
                start = np.array(request.state.pose.position, dtype=np.float32)
                goal = np.array(request.goal.position, dtype=np.float32)
                waypoints = np.linspace(start, goal, 8).astype(np.float32)
                return Trajectory(
                    stamp_ns=time.time_ns(),
                    planner="peer",
                    goal_id=request.goal.goal_id,
                    dt_s=0.1,
                    waypoints=waypoints,
                )

            node.queryable(keys.PLANNER_PLAN.at("uav1"), plan)
            print("ready", flush=True)
            while node.running:
                node.wait(0.1)
        elif role == "hold":
            print("ready", flush=True)
            while node.running:
                node.wait(0.1)
        else:
            raise SystemExit(f"unknown role {role}")


if __name__ == "__main__":
    main()
