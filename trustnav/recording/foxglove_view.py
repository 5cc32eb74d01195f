"""Pure conversion of trustnav messages into Foxglove's own message types.

Foxglove and Lichtblick cannot decode msgpack, so the recorder and the dashboard bridge also emit
these: camera and reliability heatmap as images, ESDF obstacles as a point cloud, trajectories as a
scene update, poses as frame transforms, everything else as JSON. Frame names: "world" (ENU),
"<ns>/base_link" (body FLU), "<ns>/camera" (optical).
"""

from dataclasses import dataclass
from typing import Any

import numpy as np
from foxglove import messages as fox

from trustnav_schemas import keys
from trustnav_schemas.geometry import Pose
from trustnav_schemas.messages import (
    EsdfMap,
    Goal,
    Message,
    ReliabilityMap,
    RgbdFrame,
    Trajectory,
    VehicleState,
)

WORLD = "world"


@dataclass(frozen=True)
class View:
    """One Foxglove message to publish on ``topic``, or a JSON object when ``json`` is set."""

    topic: str
    message: Any | None = None
    json: dict | None = None


def _time(stamp_ns: int) -> fox.Timestamp:
    return fox.Timestamp(stamp_ns // 1_000_000_000, stamp_ns % 1_000_000_000)


def _transform(stamp_ns: int, parent: str, child: str, pose: Pose) -> fox.FrameTransform:
    w, x, y, z = pose.orientation
    return fox.FrameTransform(
        timestamp=_time(stamp_ns),
        parent_frame_id=parent,
        child_frame_id=child,
        translation=fox.Vector3(x=pose.position[0], y=pose.position[1], z=pose.position[2]),
        rotation=fox.Quaternion(x=x, y=y, z=z, w=w),
    )


def reliability_colours(reliability: np.ndarray) -> np.ndarray:
    """uint8 (H, W) reliability (0 = unreliable) -> rgb8 (H, W, 3), red unreliable to green reliable."""
    m = reliability.astype(np.float32) / 255.0
    rgb = np.empty((*m.shape, 3), dtype=np.uint8)
    rgb[..., 0] = np.clip(255 * (1.0 - m) * 1.6, 0, 255)
    rgb[..., 1] = np.clip(255 * m * 1.2, 0, 255)
    rgb[..., 2] = 40
    return rgb


def _image(stamp_ns: int, frame: str, pixels: np.ndarray, encoding: str) -> fox.RawImage:
    pixels = np.ascontiguousarray(pixels)
    return fox.RawImage(
        timestamp=_time(stamp_ns),
        frame_id=frame,
        width=pixels.shape[1],
        height=pixels.shape[0],
        encoding=encoding,
        step=pixels.strides[0],
        data=pixels.tobytes(),
    )


def _frame_views(ns: str, frame: RgbdFrame) -> list[View]:
    camera = f"{ns}/camera"
    k = frame.intrinsics
    return [
        View(f"/{ns}/camera/image", _image(frame.stamp_ns, camera, frame.rgb, "rgb8")),
        View(f"/{ns}/camera/depth", _image(frame.stamp_ns, camera, frame.depth_m(), "32FC1")),
        View(
            f"/{ns}/camera/calibration",
            fox.CameraCalibration(
                timestamp=_time(frame.stamp_ns),
                frame_id=camera,
                width=k.width,
                height=k.height,
                distortion_model="plumb_bob",
                D=[0.0] * 5,
                K=[k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0],
                R=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                P=[k.fx, 0.0, k.cx, 0.0, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0],
            ),
        ),
        View(
            "/tf",
            fox.FrameTransforms(
                transforms=[_transform(frame.stamp_ns, WORLD, camera, frame.T_world_camera)]
            ),
        ),
    ]


def esdf_obstacle_points(esdf: EsdfMap, max_points: int = 60_000) -> np.ndarray:
    """Observed voxels within half a voxel of a hard (layer 1) or soft (layer 2) obstacle:
    float32 (N, 4) rows of world x, y, z [m] and layer, subsampled to at most ``max_points``."""
    half = esdf.resolution_m * 0.5
    observed = esdf.observed > 0
    layers = []
    for value, grid in ((1.0, esdf.hard), (2.0, esdf.soft)):
        index = np.argwhere((grid.astype(np.float32) <= half) & observed)
        if len(index):
            layers.append(
                np.column_stack([index.astype(np.float32), np.full(len(index), value, np.float32)])
            )
    cloud = np.concatenate(layers) if layers else np.zeros((0, 4), np.float32)
    if len(cloud) > max_points:
        cloud = cloud[np.linspace(0, len(cloud) - 1, max_points).astype(int)]
    cloud[:, :3] = cloud[:, :3] * esdf.resolution_m + np.asarray(esdf.origin, np.float32)
    return cloud


def _esdf_cloud(esdf: EsdfMap) -> fox.PointCloud:
    cloud = esdf_obstacle_points(esdf)
    fields = [
        fox.PackedElementField(
            name=name, offset=4 * i, type=fox.PackedElementFieldNumericType.Float32
        )
        for i, name in enumerate(("x", "y", "z", "layer"))
    ]
    return fox.PointCloud(
        timestamp=_time(esdf.stamp_ns),
        frame_id=WORLD,
        point_stride=16,
        fields=fields,
        data=np.ascontiguousarray(cloud, dtype=np.float32).tobytes(),
    )


def _line(
    points: np.ndarray, colour: tuple[float, float, float, float], thickness: float
) -> fox.LinePrimitive:
    return fox.LinePrimitive(
        type=fox.LinePrimitiveLineType.LineStrip,
        thickness=thickness,
        scale_invariant=True,
        points=[fox.Point3(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in points],
        color=fox.Color(r=colour[0], g=colour[1], b=colour[2], a=colour[3]),
    )


def _trajectory_scene(ns: str, plan: Trajectory) -> fox.SceneUpdate:
    lines = [_line(plan.waypoints, (0.1, 0.9, 0.2, 1.0), 4.0)]
    if plan.candidates is not None:
        for i, candidate in enumerate(plan.candidates):
            if i != plan.chosen:
                lines.append(_line(candidate, (0.6, 0.6, 0.9, 0.35), 1.5))
    entity = fox.SceneEntity(
        timestamp=_time(plan.stamp_ns), frame_id=WORLD, id=f"{ns}/plan", lines=lines
    )
    return fox.SceneUpdate(entities=[entity])


def _goal_scene(ns: str, goal: Goal) -> fox.SceneUpdate:
    x, y, z = goal.position
    sphere = fox.SpherePrimitive(
        pose=fox.Pose(position=fox.Vector3(x=x, y=y, z=z), orientation=fox.Quaternion(w=1.0)),
        size=fox.Vector3(x=2 * goal.tolerance_m, y=2 * goal.tolerance_m, z=2 * goal.tolerance_m),
        color=fox.Color(r=1.0, g=0.8, b=0.1, a=0.6),
    )
    return fox.SceneUpdate(
        entities=[
            fox.SceneEntity(
                timestamp=_time(goal.stamp_ns), frame_id=WORLD, id=f"{ns}/goal", spheres=[sphere]
            )
        ]
    )


def views(key_expr: str, message: Message) -> list[View]:
    """The Foxglove messages that show ``message`` published on ``key_expr``."""
    ns = key_expr.split("/")[1] if key_expr.startswith(f"{keys.ROOT}/") else "unknown"
    if isinstance(message, RgbdFrame):
        return _frame_views(ns, message)
    if isinstance(message, ReliabilityMap):
        return [
            View(
                f"/{ns}/reliability/heatmap",
                _image(
                    message.stamp_ns,
                    f"{ns}/camera",
                    reliability_colours(message.reliability),
                    "rgb8",
                ),
            )
        ]
    if isinstance(message, EsdfMap):
        return [View(f"/{ns}/mapping/obstacles", _esdf_cloud(message))]
    if isinstance(message, Trajectory):
        return [View(f"/{ns}/planner/trajectories", _trajectory_scene(ns, message))]
    if isinstance(message, Goal):
        return [View(f"/{ns}/planner/goal_marker", _goal_scene(ns, message))]
    if isinstance(message, VehicleState):
        return [
            View(
                "/tf",
                fox.FrameTransforms(
                    transforms=[
                        _transform(message.stamp_ns, WORLD, f"{ns}/base_link", message.pose)
                    ]
                ),
            ),
            View(f"/{ns}/vehicle/status", json=_jsonable(message, drop=("pose",))),
        ]
    return [View(f"/{key_expr.removeprefix(keys.ROOT + '/')}/json", json=_jsonable(message))]


def _jsonable(message: Message, drop: tuple[str, ...] = ()) -> dict:
    data = message.model_dump(mode="json", exclude=set(drop))
    return {k: v for k, v in data.items() if not isinstance(v, list) or len(v) <= 64}
