"""Each stage of a closed-loop flight as one call: the core its service runs, on the message the
service would receive, giving the message the service would publish.

tests/eval/test_flight_stages.py feeds the same inputs to the services (real processes on a real
bus) and checks they publish what these give.
"""

from __future__ import annotations

import numpy as np

from trustnav_mapping.core import MappingCore
from trustnav_mapping.service import grid_centre
from trustnav_mapping.service import to_message as esdf_message
from trustnav_reliability.service import to_message as reliability_message
from trustnav_schemas.messages import EsdfMap, ReliabilityMap, RgbdFrame, VehicleState


def render(camera, state: VehicleState, frame_id: int, stamp_ns: int) -> RgbdFrame:
    """trustnav service sim_camera: the frame seen from the newest vehicle state."""
    return camera.frame(state, frame_id, stamp_ns)


def infer(predictor, frame: RgbdFrame, stamp_ns: int, latency_ms: float = 0.0) -> ReliabilityMap:
    """trustnav service reliability: the student's map and tokens of one frame."""
    prediction = predictor.predict(frame.rgb, frame.depth_m())
    return reliability_message(frame, prediction, predictor.model_id, latency_ms, stamp_ns)


def map_frame(
    core: MappingCore,
    frame: RgbdFrame,
    reliability: ReliabilityMap | None,
    vehicle_position: tuple[float, float, float] | None,
) -> EsdfMap:
    """trustnav service mapping: one frame (with its reliability map, or depth only) folded into
    the map, the local ESDF centred on the vehicle."""
    T = frame.T_world_camera.matrix()
    local = core.update(
        frame.depth_m(),
        frame.intrinsics.focal_centre(),
        T,
        None if reliability is None else np.asarray(reliability.reliability),
        frame.stamp_ns,
        grid_centre(T, vehicle_position),
        True,
    )
    return esdf_message(local, frame.frame_id)
