"""The gateway's control cycle without I/O: telemetry in, plans and maps offered to the supervisor,
its decision turned into the SET_POSITION_TARGET_LOCAL_NED to send.

The service (service.py) drives it from the MAVLink link and the bus in real time; the closed-loop
evaluation drives the same object in simulated time, so both fly exactly the same rules.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from trustnav_gateway import protocol, setpoints
from trustnav_gateway.setpoints import Plan
from trustnav_gateway.supervisor import Decision, Supervisor, SupervisorConfig, VehicleSnapshot
from trustnav_schemas.messages import EsdfMap, Trajectory


def vehicle_snapshot(
    tracker: protocol.StateTracker, connected: bool, now_s: float
) -> VehicleSnapshot:
    """What the supervisor needs of the vehicle at ``now_s`` [s, the tracker's clock]."""
    return VehicleSnapshot(
        position=tracker.predicted_position(now_s),
        velocity=tracker.velocity.copy(),
        connected=connected,
        armed=tracker.armed,
        mode=tracker.mode,
        flying=tracker.flying,
        position_age_s=now_s - tracker.position_time_s,
    )


class Controller:
    """The supervisor plus the setpoint it asks for; one per vehicle, one thread.

    yaw_along_path: the heading follows the path (and a hold may turn it, rule 9), else the
    autopilot keeps it. target: (system, component) of the autopilot."""

    def __init__(
        self, config: SupervisorConfig, yaw_along_path: bool, target: tuple[int, int]
    ) -> None:
        self.supervisor = Supervisor(config)
        self.yaw_along_path = yaw_along_path
        self.target = target
        self._last_yaw: float | None = None

    def offer_map(self, esdf: EsdfMap, now_ns: int, vehicle: VehicleSnapshot) -> None:
        """A new ESDF from mapping (ValueError when it is unusable)."""
        self.supervisor.offer_map(esdf, now_ns, vehicle)

    def offer_trajectory(
        self, trajectory: Trajectory, now_ns: int, vehicle: VehicleSnapshot
    ) -> bool:
        """A decoded plan from the planner: accepted or refused (with a SafetyEvent)."""
        plan = Plan.from_arrays(
            trajectory.stamp_ns, trajectory.dt_s, trajectory.waypoints, trajectory.velocities
        )
        return self.supervisor.offer(plan, now_ns, vehicle if vehicle.connected else None)

    def decide(
        self, now_ns: int, vehicle: VehicleSnapshot, boot_ms: int
    ) -> tuple[Decision, mavlink.MAVLink_set_position_target_local_ned_message | None]:
        """This cycle's decision and the setpoint to send for it (None: send nothing)."""
        decision = self.supervisor.step(now_ns, vehicle)
        if decision.action == "track":
            if decision.sample.yaw is not None:
                self._last_yaw = decision.sample.yaw
            message = setpoints.tracking_setpoint(
                decision.sample, boot_ms, *self.target, self.yaw_along_path, self._last_yaw
            )
        elif decision.action == "hold":
            # Rule 9 turns the heading only where the gateway owns it (yaw_along_path).
            yaw = decision.hold_yaw if self.yaw_along_path else None
            if yaw is not None:
                self._last_yaw = yaw  # tracking resumes from the heading looked at
            message = setpoints.hold_setpoint(decision.hold_position, boot_ms, *self.target, yaw)
        else:
            message = None
        return decision, message
