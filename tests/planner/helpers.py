"""Small planner inputs the tests share: a tiny random checkpoint and valid bus messages."""

import numpy as np
import torch

from trustnav_planner.checkpoint import PlannerCheckpoint
from trustnav_planner.model import ConditionalUnet1D, DenoiserConfig
from trustnav_planner.representation import Normalizer
from trustnav_planner.sampler import NoiseScheduleConfig
from trustnav_schemas.geometry import Intrinsics, Pose, optical_pose, quaternion_from_yaw
from trustnav_schemas.messages import EsdfMap, Goal, ReliabilityMap, VehicleState

NOW = 1_700_000_000_000_000_000
H = 16


def tiny_denoiser_config(**fields) -> DenoiserConfig:
    """The smallest denoiser the tests build (H waypoints unless ``fields`` say otherwise)."""
    tiny = dict(
        horizon=H,
        down_dims=(8, 16),
        n_groups=4,
        time_embed_dim=8,
        cond_embed_dim=8,
        attention_heads=2,
    )
    return DenoiserConfig(**{**tiny, **fields})


def tiny_checkpoint() -> PlannerCheckpoint:
    """An untrained planner over H waypoints, 6 x 16 image tokens and 4 x 4 reliability tokens."""
    torch.manual_seed(0)
    cfg = tiny_denoiser_config(
        n_image_tokens=6, image_token_dim=16, n_reliability_tokens=4, reliability_token_dim=4
    )
    lines = np.stack([np.linspace(0, 1, H)[:, None] * np.array([3.0, y, 0.2]) for y in (-1.0, 1.0)])
    return PlannerCheckpoint(
        ConditionalUnet1D(cfg),
        Normalizer.fit(lines, "ego"),
        NoiseScheduleConfig(num_train_timesteps=20),
        {"model_id": "test"},
    )


def state(stamp: int = NOW, yaw: float = 0.3) -> VehicleState:
    s = VehicleState.example()
    return s.model_copy(
        update={
            "stamp_ns": stamp,
            "pose": Pose(position=(1.0, 2.0, 1.5), orientation=quaternion_from_yaw(yaw)),
        }
    )


def esdf(value: float = 2.0, stamp: int = NOW) -> EsdfMap:
    shape = (80, 80, 30)
    return EsdfMap(
        stamp_ns=stamp,
        source_frame_id=1,
        origin=(-3.0, -2.0, 0.0),
        resolution_m=0.1,
        truncation_m=2.0,
        hard=np.full(shape, value, np.float16),
        soft=np.full(shape, 2.0, np.float16),
        observed=np.ones(shape, np.uint8),
        used_reliability=True,
    )


def camera_pose(position=(1.0, 2.0, 1.5), yaw: float = 0.3) -> Pose:
    """The optical frame (x right, y down, z ahead) of a level camera facing ``yaw``."""
    return Pose.from_matrix(optical_pose(position, yaw))


def reliability(
    stamp: int = NOW, values: np.ndarray | None = None, geometry: bool = True
) -> ReliabilityMap:
    """A 8x6 map (uint8 ``values``, default 200 everywhere) from a 90-degree camera on the
    vehicle of ``state()``; geometry=False: without the camera geometry (a version-1 map)."""
    return ReliabilityMap(
        stamp_ns=stamp,
        camera="c",
        source_frame_id=1,
        source_stamp_ns=stamp,
        reliability=np.full((6, 8), 200, np.uint8) if values is None else values,
        image_tokens=np.zeros((6, 16), np.float16),
        image_token_grid=(2, 3),
        reliability_tokens=np.ones((4, 4), np.float16),
        reliability_token_grid=(2, 2),
        model_id="r",
        intrinsics=Intrinsics(width=8, height=6, fx=4.0, fy=4.0, cx=3.5, cy=2.5)
        if geometry
        else None,
        T_world_camera=camera_pose() if geometry else None,
    )


def goal(goal_id: int = 7, stamp: int = NOW, position=(3.0, 2.5, 1.5)) -> Goal:
    return Goal(stamp_ns=stamp, goal_id=goal_id, position=position)
