"""The mapping evaluation: glass detection with and without reliability, and the CLI on a real
dataset directory (written with the dataset module, true distances from trustnav_sim)."""

import json

import numpy as np
import pytest
import typer
from testutil import write_dataset
from typer.testing import CliRunner

from trustnav_eval import offline_cli
from trustnav_eval.mapping_eval import EvalFrame, evaluate_frames
from trustnav_mapping.synthetic import Box, BoxWorld, intrinsics_for, look_at

WIDTH, HEIGHT = 160, 120


def box_frames(world: BoxWorld, n: int = 4):
    """Frames looking at the room's glass pane from a short path; the glass is a surface in
    depth_true and marked by the world's reliability 0."""
    solid = BoxWorld([Box(b.lo, b.hi, glossy=b.glossy) for b in world.boxes])
    K = intrinsics_for(WIDTH, HEIGHT)
    for i in range(n):
        eye = np.array([4.5, 6.0 + 0.3 * i, 1.5])
        T = look_at(eye, eye + np.array([1.0, 0.2 - 0.08 * i, -0.1]))
        depth, m = world.render(K, HEIGHT, WIDTH, T)
        depth_true, _ = solid.render(K, HEIGHT, WIDTH, T)
        yield EvalFrame("room", depth, m, m, m == 0, depth_true, K, T)


def test_glass_detection_needs_the_reliability_layers():
    world = BoxWorld.room()
    result = evaluate_frames(box_frames(world), lambda scene: world.signed_distance)
    assert result["n_frames"] == 4 and result["glass_cells"] > 500
    assert result["glass_detection"]["with_reliability"] >= 0.9
    assert result["glass_detection"]["depth_only"] < 0.5


def test_esdf_error_is_within_a_voxel_and_a_half_without_hazards():
    plain = BoxWorld([b for b in BoxWorld.room().boxes if not (b.glass or b.glossy)])
    result = evaluate_frames(box_frames(plain), lambda scene: plain.signed_distance)
    assert result["glass_cells"] == 0 and result["glass_detection"]["depth_only"] is None
    assert result["esdf_median_abs_error_m"] <= 1.5 * result["voxel_m"]


def write_room_dataset(directory, world: BoxWorld) -> None:
    """A one-scene test split in the trustnav dataset format, with the scene as sim JSON."""
    scene_module = pytest.importorskip("trustnav_sim.scene")
    inner = [
        b for b in world.boxes if b.lo[0] >= 0 and b.hi[0] <= 10 and b.lo[1] >= 0 and b.hi[1] <= 10
    ]
    inner = [b for b in inner if b.hi[2] < 4.0 and b.lo[2] >= 0 and (b.hi[0] - b.lo[0]) < 9]
    scene = scene_module.Scene(
        name="room",
        bounds=((0.0, 0.0, 0.0), (10.0, 10.0, 4.0)),
        boxes=[
            scene_module.Box(
                center=tuple((np.array(b.lo) + b.hi) / 2),
                size=tuple(np.array(b.hi) - b.lo),
                material="glass" if b.glass else "glossy" if b.glossy else "diffuse",
            )
            for b in inner
        ],
        lights=[],
    )
    (directory / "scenes").mkdir(parents=True)
    scene_module.save_scene(scene, directory / "scenes" / "room.json")
    samples = []
    for frame in box_frames(world, 3):
        samples.append(
            {
                "rgb": np.zeros((HEIGHT, WIDTH, 3), np.uint8),
                "depth_stereo": frame.depth,
                "depth_true": frame.depth_true,
                "material": np.where(frame.glass, 2, 1).astype(np.uint8),
                "teacher": frame.teacher,
                "intrinsics": np.array(frame.intrinsics),
                "T_world_camera": frame.T_world_camera,
                "T_world_ego": np.eye(4),
                "v0": np.zeros(3, np.float32),
                "goal": np.ones(3, np.float32),
                "trajectory": np.zeros((4, 3), np.float32),
                "scene_id": np.array("room"),
            }
        )
    write_dataset(
        directory,
        [("room", "test", samples)],
        resolution=(WIDTH, HEIGHT),
        horizon=4,
        material_names={"0": "none", "1": "diffuse", "2": "glass"},
    )


def test_eval_cli_on_a_dataset_directory(tmp_path):
    write_room_dataset(tmp_path / "data", BoxWorld.room())
    app = typer.Typer()
    app.command("mapping")(offline_cli.mapping)
    app.command("other")(offline_cli.planner)  # two commands, so "mapping" stays a subcommand
    result = CliRunner().invoke(app, ["mapping", "--data", str(tmp_path / "data"), "--json"])
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout.strip().splitlines()[-1])
    assert set(out) >= {"esdf_median_abs_error_m", "voxel_m", "glass_detection", "n_frames"}
    assert out["n_frames"] == 3 and out["reliability_input"] == "teacher"
    assert out["glass_detection"]["with_reliability"] > out["glass_detection"]["depth_only"]
    empty = CliRunner().invoke(app, ["mapping", "--data", str(tmp_path / "data"), "--split", "val"])
    assert empty.exit_code == 2 and "holds no samples" in empty.output


@pytest.mark.slow  # imports torch and transformers: ~20 s on a shared CPU
def test_eval_cli_runs_a_reliability_checkpoint(tmp_path):
    checkpoint = pytest.importorskip("trustnav_reliability.checkpoint")
    from reliability.conftest import tiny_student_config

    from trustnav_reliability.model import ReliabilityStudent

    student = ReliabilityStudent(tiny_student_config())
    checkpoint.save_student(tmp_path / "student", student, {"steps": 0})
    write_room_dataset(tmp_path / "data", BoxWorld.room())
    app = typer.Typer()
    app.command("mapping")(offline_cli.mapping)
    app.command("other")(offline_cli.planner)  # two commands, so "mapping" stays a subcommand
    args = ["mapping", "--data", str(tmp_path / "data"), "--json"]
    result = CliRunner().invoke(app, [*args, "--reliability-ckpt", str(tmp_path / "student")])
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout.strip().splitlines()[-1])
    assert out["reliability_input"] == str(tmp_path / "student") and out["n_frames"] == 3
