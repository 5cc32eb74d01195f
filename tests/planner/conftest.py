"""A tiny synthetic trustnav dataset on disk (real manifest and shards) plus random features."""

from pathlib import Path

import numpy as np
import pytest
import torch
from testutil import write_dataset

from trustnav_schemas.geometry import R_FLU_OPTICAL

# Tiny tensors: one intra-op thread avoids oversubscribing the shared cores (20x faster under load).
torch.set_num_threads(1)

WIDTH, HEIGHT, HORIZON, DT = 32, 24, 16, 0.1
# Camera optical frame at the ego origin looking along ego x: x_c = -y_e, y_c = -z_e, z_c = x_e.
R_EGO_CAMERA = R_FLU_OPTICAL  # the camera looks along the ego frame's x


def make_sample(rng: np.random.Generator, yaw: float) -> dict:
    """Straight-ish flight towards a goal a few metres ahead, with a smooth lateral bend."""
    speed = rng.uniform(0.5, 1.5)
    bend = rng.uniform(-0.5, 0.5)
    t = np.arange(HORIZON) * DT
    traj = np.stack([speed * t, bend * t**2, 0.05 * t], axis=-1).astype(np.float32)
    t_world_ego = np.eye(4)
    t_world_ego[:3, :3] = [[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]]
    t_world_ego[:3, 3] = [*rng.uniform(-2, 2, 2), rng.uniform(1.0, 2.0)]
    t_world_camera = t_world_ego.copy()
    t_world_camera[:3, :3] = t_world_ego[:3, :3] @ R_EGO_CAMERA
    teacher = np.ones((HEIGHT, WIDTH), np.float32)
    teacher[:, : WIDTH // 2] = 0.2  # the left half of the image is unreliable
    return {
        "rgb": rng.integers(0, 255, (HEIGHT, WIDTH, 3), dtype=np.uint8),
        "depth_stereo": np.full((HEIGHT, WIDTH), 3.0, np.float32),
        "depth_true": np.full((HEIGHT, WIDTH), 3.0, np.float32),
        "material": np.zeros((HEIGHT, WIDTH), np.uint8),
        "teacher": teacher,
        "intrinsics": np.array([20.0, 20.0, WIDTH / 2 - 0.5, HEIGHT / 2 - 0.5]),
        "T_world_camera": t_world_camera,
        "T_world_ego": t_world_ego,
        "v0": np.array([speed, 0.0, 0.05], np.float32),
        "goal": traj[-1] + np.array([0.5, 0.0, 0.0], np.float32),
        "trajectory": traj,
        "scene_id": np.array("scene-0"),
    }


def write_planner_dataset(root: Path, samples: dict[str, list[dict]]) -> Path:
    """A one-scene dataset at ``root``: a shard of ``samples[split]`` per split, and the scene's file
    (scene-0, a 20 x 20 x 4 m room with a glass slab across x = 4)."""
    from trustnav_sim.scene import Box, Light, Scene, save_scene

    (root / "scenes").mkdir()
    room = Scene(
        name="scene-0",
        bounds=((-10.0, -10.0, 0.0), (10.0, 10.0, 4.0)),
        boxes=[Box(center=(4.0, 0.0, 1.5), size=(0.5, 3.0, 3.0), material="glass")],
        lights=[Light(position=(0.0, 0.0, 3.5), intensity=1.0)],
    )
    save_scene(room, root / "scenes" / "scene-0.json")
    return write_dataset(
        root,
        [("scene-0", split, split_samples) for split, split_samples in samples.items()],
        resolution=(WIDTH, HEIGHT),
        horizon=HORIZON,
        material_names={"0": "diffuse"},
        dt_s=DT,
    )


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("planner-data")
    rng = np.random.default_rng(0)
    counts = {"train": 48, "val": 16}
    samples = {
        split: [make_sample(rng, rng.uniform(-np.pi, np.pi)) for _ in range(n)]
        for split, n in counts.items()
    }
    write_planner_dataset(root, samples)
    features = root / "features"
    features.mkdir()
    for split, n in counts.items():
        np.savez(
            features / f"{split}.npz", image_tokens=rng.normal(size=(n, 6, 16)).astype(np.float16)
        )
    return root
