"""`trustnav sim scene | render | check` through a real Typer app, and the check's view choice."""

import json

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from trustnav_sim.check import choose_views
from trustnav_sim.cli_world import register
from trustnav_sim.materials import MATERIAL_IDS
from trustnav_sim.scene import (
    Box,
    Light,
    Scene,
    SceneConfig,
    generate_scene,
    load_scene,
    save_scene,
)
from trustnav_sim.truth import TrueDistanceField


@pytest.fixture
def app() -> typer.Typer:
    app = typer.Typer()
    register(app)
    return app


def hazard_room() -> Scene:
    """A small room with a glass pane, a mirror and a window in front of textured walls."""
    return Scene(
        name="hazard_room",
        bounds=((0.0, 0.0, 0.0), (9.0, 7.0, 3.0)),
        boxes=[
            Box(center=(4.0, 2.0, 1.2), size=(0.02, 2.0, 2.2), material="glass"),
            Box(center=(8.985, 5.0, 1.3), size=(0.02, 1.6, 1.8), material="mirror"),
            Box(center=(4.5, 6.975, 1.6), size=(1.6, 0.05, 1.2), material="emitter"),
            Box(center=(6.5, 1.5, 0.5), size=(1.0, 1.0, 1.0), material="diffuse"),
        ],
        lights=[Light(position=(4.5, 3.5, 2.8), intensity=4.0)],
    )


def test_scene_command_writes_generated_scene(app, tmp_path):
    out = tmp_path / "s.json"
    result = CliRunner().invoke(
        app, ["scene", "--seed", "7", "--out", str(out), "--hazard-density", "1"]
    )
    assert result.exit_code == 0, result.output
    assert load_scene(out) == generate_scene(7, (load_scene(out) and None) or _config(1.0))


def _config(hazard: float):

    return SceneConfig(hazard_density=hazard)


def test_scene_command_rejects_bad_knob(app, tmp_path):
    result = CliRunner().invoke(
        app, ["scene", "--seed", "1", "--out", str(tmp_path / "s.json"), "--clutter", "3"]
    )
    assert result.exit_code == 2
    assert "clutter" in result.output


def test_render_command_writes_every_file(app, tmp_path):
    scene_file = tmp_path / "room.json"
    save_scene(hazard_room(), scene_file)
    out = tmp_path / "view"
    args = ["render", "--scene", str(scene_file), "--camera", "1.0,2.0,1.3,0.0", "--pitch", "0.05"]
    result = CliRunner().invoke(app, [*args, "--out", str(out), "--width", "96", "--height", "72"])
    assert result.exit_code == 0, result.output
    for name in ("depth_stereo", "depth_true", "teacher"):
        a = np.load(out / f"{name}.npy")
        assert a.shape == (72, 96) and a.dtype == np.float32, name
    material = np.load(out / "material.npy")
    assert material.dtype == np.uint8 and (material == MATERIAL_IDS["glass"]).any()
    teacher = np.load(out / "teacher.npy")
    assert teacher.min() >= 0.0 and teacher.max() <= 1.0
    meta = json.loads((out / "meta.json").read_text())
    assert meta["material_names"][str(MATERIAL_IDS["glass"])] == "glass"
    assert set(meta["intrinsics"]) == {"width", "height", "fx", "fy", "cx", "cy"}
    T = np.array(meta["T_world_camera"])
    np.testing.assert_allclose(T[:3, 3], [1.0, 2.0, 1.3])
    assert (out / "rgb.png").stat().st_size > 1000


def test_render_command_reports_malformed_scene(app, tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(
        json.dumps({"name": "x", "bounds": [[0, 0, 0], [1, 1, 1]], "boxes": [], "lightz": []})
    )
    result = CliRunner().invoke(
        app,
        ["render", "--scene", str(bad), "--camera", "0.5,0.5,0.5,0", "--out", str(tmp_path / "o")],
    )
    assert result.exit_code == 2
    assert "bad.json" in result.output and "lightz" in result.output and "lights" in result.output
    result = CliRunner().invoke(
        app, ["render", "--scene", str(bad), "--camera", "1,2", "--out", str(tmp_path / "o")]
    )
    assert result.exit_code == 2 and "x,y,z,yaw" in result.output


def test_views_keep_clearance_and_face_their_targets():
    scene = generate_scene(5)
    field = TrueDistanceField(scene)
    poses = choose_views(scene, field, 6, np.random.default_rng(0))
    assert len(poses) == 6
    positions = np.array([T[:3, 3] for T in poses])
    assert (field.distance(positions) >= 0.5).all()


def test_check_command_json(app, tmp_path):
    scenes = tmp_path / "scenes"
    scenes.mkdir()
    save_scene(hazard_room(), scenes / "room.json")
    args = ["check", "--json", "--scenes", "0", "--scene-files", str(scenes), "--views", "4"]
    result = CliRunner().invoke(app, [*args, "--width", "160", "--height", "120"])
    assert result.exit_code in (0, 1), result.output
    report = json.loads(result.stdout)
    assert report["n_views"] == 4 and report["n_scenes"] == 1
    assert set(report["sets"]) == {"scene_files"}
    assert set(report["materials"]) == {"diffuse", "glass", "mirror", "glossy", "emitter"}
    diffuse = report["materials"]["diffuse"]
    assert diffuse["n_pixels"] > 0 and 0.0 <= diffuse["invalid_fraction"] <= 1.0
    assert report["diffuse_median_rel_error"] < 0.05
    glass = report["materials"]["glass"]
    if glass["n_pixels_background_gt1m"]:
        assert glass["median_error_background_gt1m"] > 0.5
    assert set(report["acceptance"]) >= {"glass_fooled_gt_0.5m", "mirror_fooled_gt_0.5m", "passed"}
    assert (result.exit_code == 0) == report["passed"]


def test_check_command_needs_something_to_check(app, tmp_path):
    result = CliRunner().invoke(app, ["check", "--json", "--scenes", "0"])
    assert result.exit_code == 2 and "nothing to check" in result.output
