"""Flying one job (a flight, a method, its ablations) in a worker process, with what the worker
keeps between flights: the reliability runtime, the planner checkpoints, the last scenes.

Nothing kept changes a flight's outcome: every flight gets a fresh mapping core, gateway
controller and vehicle, and its planner is reset to the flight's own noise seed.
"""

from __future__ import annotations

import hashlib
import logging
import math
import os
import time
import traceback
from collections import OrderedDict
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from trustnav_eval.flights.loop import Components, Flight, FlightSettings, auto_timeout
from trustnav_eval.flights.methods import method, resolve_ablation, stack_config
from trustnav_eval.flights.metrics import flight_metrics
from trustnav_eval.flights.suites import FlightSpec

logger = logging.getLogger(__name__)

#: the planner's shipped checkpoints: one folder per variant
SHIPPED_CHECKPOINTS = Path(__import__("trustnav_planner").__file__).parent / "checkpoints"


@dataclass(frozen=True)
class Job:
    """One closed-loop flight to fly: a pair, a method, the ablations switched off ('' none)."""

    spec: FlightSpec
    method: str
    ablation: str = ""

    @property
    def key(self) -> tuple[str, str, str]:
        return (self.spec.flight_id, self.method, self.ablation)

    def row(self) -> dict:
        """The job's columns of its flights.jsonl row (the metrics follow them)."""
        spec = self.spec
        return {
            "flight_id": spec.flight_id,
            "suite": spec.suite,
            "family": spec.family,
            "layout": spec.layout.layout_id,
            "method": self.method,
            "ablation": self.ablation,
            "crosses": ",".join(spec.crosses),
            "start": list(spec.start),
            "goal": list(spec.goal),
            "expert_time_s": spec.expert_time_s,
            "expert_length_m": spec.expert_length_m,
        }

    @property
    def noise_seed(self) -> int:
        """The planner's sampling seed: the flight's own, the same for every method."""
        digest = hashlib.sha256(self.spec.flight_id.encode()).digest()
        return int.from_bytes(digest[:4], "little")


def limit_threads() -> None:
    """One thread per library in each worker: workers, not threads, use the cores."""
    for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[name] = "1"
    import cv2
    import torch
    from threadpoolctl import threadpool_limits

    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    threadpool_limits(limits=1)


class Worker:
    """Builds each job's stack from cached parts and flies it."""

    def __init__(self, reliability_checkpoint: str | None = None, checkpoints_dir=None) -> None:
        self.reliability_checkpoint = reliability_checkpoint
        self.checkpoints_dir = checkpoints_dir
        self._predictor = None
        self._planners: dict[str, object] = {}
        self._scenes: OrderedDict[str, tuple] = OrderedDict()

    def predictor(self):
        if self._predictor is None:
            from trustnav_reliability.runtime import ReliabilityPredictor

            backend = "onnx"
            self._predictor = ReliabilityPredictor.load(
                self.reliability_checkpoint, backend, None, None, 1
            )
        return self._predictor

    def diffusion_planner(self, variant: str):
        if variant not in self._planners:
            from trustnav_planner.checkpoint import load_checkpoint
            from trustnav_planner.plan import Planner, PlannerConfig

            directory = (self.checkpoints_dir or SHIPPED_CHECKPOINTS) / variant
            checkpoint = load_checkpoint(directory)
            self._planners[variant] = Planner(checkpoint, PlannerConfig(), planner_id=variant)
        return self._planners[variant]

    def scene(self, spec: FlightSpec):
        """(scene, true distance field, camera) of the flight's layout, the last two kept."""
        key = spec.layout.layout_id
        if key not in self._scenes:
            from trustnav_sim.sim_camera import SimCamera
            from trustnav_sim.truth import TrueDistanceField

            scene = spec.layout.load()
            self._scenes[key] = (scene, TrueDistanceField(scene), SimCamera(scene))
            while len(self._scenes) > 2:
                self._scenes.popitem(last=False)
        self._scenes.move_to_end(key)
        return self._scenes[key]

    def components(self, job: Job) -> tuple[Components, object]:
        """The flight's stack (see loop.Components) and its scene's true distance field."""
        from trustnav.demo.run import OCCUPANCY_CLEARANCE_M, geofences
        from trustnav_eval.flights.search import SearchPlanner
        from trustnav_gateway.control import Controller
        from trustnav_gateway.supervisor import SupervisorConfig
        from trustnav_mapping.core import MappingCore
        from trustnav_planner.service import PlannerSettings
        from trustnav_sim.mavlink_vehicle import SimVehicleConfig

        m = method(job.method)
        ablations = resolve_ablation(job.ablation) if job.ablation else ()
        scene, truth, camera = self.scene(job.spec)
        gateway_fence, planner_fence = geofences(scene.model_dump()["bounds"])
        base_planner = replace(PlannerSettings.model_fields["planner"].default_factory(), seed=0)
        base_supervisor = SupervisorConfig(
            geofence_min=tuple(gateway_fence["geofence_min"]),
            geofence_max=tuple(gateway_fence["geofence_max"]),
            occupancy_clearance_m=OCCUPANCY_CLEARANCE_M,
        )
        fence = (planner_fence["geofence_min"], planner_fence["geofence_max"])
        config = stack_config(m, ablations, base_planner, base_supervisor, fence)
        predictor = self.predictor() if m.reliability else None
        if m.planner == "diffusion":
            planner = self.diffusion_planner(m.checkpoint)
            planner.config = replace(config.planner, seed=job.noise_seed)
            planner.sampler.config = config.planner.sampler
            planner.reset(job.noise_seed)
        else:
            planner = SearchPlanner(scene, 32, 0.1, planner_id=m.name)
        start, goal = np.asarray(job.spec.start), np.asarray(job.spec.goal)
        floor = float(scene.bounds[0][2])
        yaw = float(math.atan2(goal[1] - start[1], goal[0] - start[0]))
        components = Components(
            camera=camera,
            predictor=predictor,
            mapping=MappingCore(config.mapping) if m.mapping else None,
            mapping_uses_reliability=m.mapping == "full",
            planner=planner,
            planner_uses_esdf=m.mapping is not None,
            controller=Controller(config.supervisor, True, (1, 1)),
            vehicle_config=SimVehicleConfig(
                start_position=(float(start[0]), float(start[1]), floor), start_yaw_rad=yaw
            ),
            occupancy_check=config.occupancy_check,
            model_id=predictor.model_id if predictor is not None else "",
        )
        return components, truth

    def fly(self, job: Job, settings: FlightSettings, on_message=None) -> dict:
        """One row of flights.jsonl: the job, its metrics, its wall time; or its error."""
        started = time.perf_counter()
        row = job.row()
        if settings.timeout_s is None:
            settings = replace(settings, timeout_s=auto_timeout(job.spec.expert_time_s))
        row["timeout_s"] = settings.timeout_s
        try:
            components, truth = self.components(job)
            flight = Flight(components, job.spec.goal, settings, on_message)
            trace = flight.run()
            row.update(
                flight_metrics(
                    trace,
                    job.spec.goal,
                    truth.distance,
                    job.spec.goal[2],
                    job.spec.expert_time_s,
                    job.spec.expert_length_m,
                )
            )
            row["error"] = ""
            row["wall_s"] = round(time.perf_counter() - started, 2)
            row["stage_wall_s"] = {k: round(v, 2) for k, v in trace.wall_s.items()}
            # The flown path every 0.2 s, for the gallery of failed flights.
            row["path"] = [[round(v, 2) for v in r[1:4]] for r in trace.truth[::10]]
        except Exception as error:  # one broken flight must not end the run
            logger.warning("flight %s (%s) failed: %s", job.spec.flight_id, job.method, error)
            row["error"] = f"{type(error).__name__}: {error}"
            row["traceback"] = traceback.format_exc(limit=8)
            row["wall_s"] = round(time.perf_counter() - started, 2)
        return row
