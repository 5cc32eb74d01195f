"""`trustnav sim scene | render | check`: write a generated scene, render one view to files, and
measure whether the simulated stereo camera fails like a real one.

Thin adapters over scene.py, render.py, teacher.py and check.py; heavy imports stay inside."""

import json
import logging
import math
import sys
from pathlib import Path

import typer

logger = logging.getLogger(__name__)

PACKAGED_SCENES = Path(__file__).parent / "scenes"


def _fail(message: str) -> None:
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(2)


def _parse_camera(text: str) -> tuple[float, float, float, float]:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != 4 or not all(math.isfinite(v) for v in values):
        _fail(f"--camera must be 'x,y,z,yaw' (metres, radians), got {text!r}")
    return values[0], values[1], values[2], values[3]


def scene_command(
    seed: int = typer.Option(..., help="Generator seed; the same seed gives the same scene."),
    out: Path = typer.Option(..., help="Scene JSON file to write."),
    clutter: float | None = typer.Option(None, help="0..1: cargo on shelves, loose pallets."),
    hazard_density: float | None = typer.Option(
        None, help="0..1: how many glass panes, mirrors, glossy zones, windows, skylights."
    ),
    glass_rooms: float | None = typer.Option(
        None, help="0..1: chance of each of up to two glass-walled rooms (default 0)."
    ),
    shelf_rows: int | None = typer.Option(None, help="Number of shelf rows (fixed)."),
    length: float | None = typer.Option(None, help="Warehouse length along x [m] (fixed)."),
    width: float | None = typer.Option(None, help="Warehouse width along y [m] (fixed)."),
    height: float | None = typer.Option(None, help="Warehouse height [m] (fixed)."),
) -> None:
    """Write a procedurally generated warehouse scene as JSON."""
    from pydantic import ValidationError

    from trustnav_sim.scene import SceneConfig, SceneError, _describe, generate_scene, save_scene

    knobs: dict = {}
    if clutter is not None:
        knobs["clutter"] = clutter
    if hazard_density is not None:
        knobs["hazard_density"] = hazard_density
    if glass_rooms is not None:
        knobs["glass_room_p"] = glass_rooms
    for name, value in (
        ("shelf_rows", shelf_rows),
        ("length_m", length),
        ("width_m", width),
        ("height_m", height),
    ):
        if value is not None:
            knobs[name] = (value, value)
    try:
        config = SceneConfig(**knobs)
    except ValidationError as error:
        _fail(f"bad scene knobs: {_describe(error)}")
    except ValueError as error:
        _fail(f"bad scene knobs: {error}")
    try:
        scene = generate_scene(seed, config)
    except SceneError as error:
        _fail(str(error))
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        save_scene(scene, out)
    except OSError as error:
        _fail(f"cannot write {out}: {error.strerror or error}")
    typer.echo(f"wrote {out} ({len(scene.boxes)} boxes, {len(scene.lights)} lights)", err=True)


def render_command(
    scene: Path = typer.Option(..., help="Scene JSON file."),
    camera: str = typer.Option(..., help="Camera 'x,y,z,yaw': position [m, world ENU], yaw [rad]."),
    pitch: float = typer.Option(0.0, help="Camera pitch [rad], positive looks up."),
    out: Path = typer.Option(
        ..., help="Directory to write rgb.png, depth_*.npy, material.npy, teacher.npy, meta.json."
    ),
    width: int = typer.Option(320, help="Image width [px]."),
    height: int = typer.Option(240, help="Image height [px]."),
) -> None:
    """Render one view of a scene: RGB, stereo and true depth, materials, teacher map, metadata."""
    import cv2
    import numpy as np

    from trustnav_schemas.geometry import optical_pose
    from trustnav_sim.camera import CameraModel
    from trustnav_sim.materials import MATERIAL_NAMES
    from trustnav_sim.render import Renderer
    from trustnav_sim.scene import SceneError, load_scene
    from trustnav_sim.teacher import MaterialTeacher

    x, y, z, yaw = _parse_camera(camera)
    try:
        scene_obj = load_scene(scene)
        model = CameraModel(width=width, height=height)
    except (SceneError, ValueError) as error:
        _fail(str(error))
    renderer = Renderer(scene_obj, model)
    T = optical_pose((x, y, z), yaw, pitch)
    obs = renderer.observe(T)
    teacher = MaterialTeacher().reliability(obs.rgb, obs.depth_stereo, obs.material, obs.saturation)
    out.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out / "rgb.png"), cv2.cvtColor(obs.rgb, cv2.COLOR_RGB2BGR))
    np.save(out / "depth_stereo.npy", obs.depth_stereo.astype(np.float32))
    np.save(out / "depth_true.npy", obs.depth_true.astype(np.float32))
    np.save(out / "material.npy", obs.material.astype(np.uint8))
    np.save(out / "teacher.npy", teacher.astype(np.float32))
    fx, fy, cx, cy = obs.intrinsics
    meta = {
        "scene": scene_obj.name,
        "scene_file": str(scene),
        "intrinsics": {"width": width, "height": height, "fx": fx, "fy": fy, "cx": cx, "cy": cy},
        "baseline_m": model.baseline_m,
        "camera": {"position": [x, y, z], "yaw": yaw, "pitch": pitch},
        "T_world_camera": obs.T_world_camera.tolist(),
        "frame": "camera optical (x right, y down, z forward) in world ENU",
        "depth": "float32 metres, z-depth, NaN invalid",
        "material_names": {str(k): v for k, v in MATERIAL_NAMES.items()},
        "teacher": "material",
    }
    (out / "meta.json").write_text(json.dumps(meta, indent=2) + "\n")
    valid = float(np.isfinite(obs.depth_stereo).mean())
    typer.echo(f"wrote {out} (stereo valid {valid:.0%})", err=True)


def check_command(
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
    scenes: int = typer.Option(3, help="Number of generated scenes (seeds seed..seed+N-1)."),
    scene_files: Path | None = typer.Option(
        None, help="Directory of hand-written scene JSON files to measure as a second set."
    ),
    views: int = typer.Option(8, help="Camera views per scene."),
    seed: int = typer.Option(1000, help="First generator seed and the view sampler's seed."),
    width: int = typer.Option(320, help="Image width [px]."),
    height: int = typer.Option(240, help="Image height [px]."),
    stereo_scale: int = typer.Option(
        1,
        help="Horizontal oversampling of the stereo matching images (1 = match at output size, "
        "the dataset's and the camera's setting).",
    ),
) -> None:
    """Measure stereo against truth per material on generated (and hand-written) scenes.

    Exits 1 when an acceptance test fails (glass and mirrors fool stereo by > 0.5 m where the
    background is > 1 m behind, glare at least half invalid, diffuse median relative error <= 5%)."""
    from rich.console import Console

    from trustnav_sim.camera import CameraModel
    from trustnav_sim.check import run_check
    from trustnav_sim.scene import SceneError, generate_scene, load_scene
    from trustnav_sim.stereo import StereoConfig

    try:
        stereo = StereoConfig(scale=stereo_scale)
    except ValueError as error:
        _fail(f"--stereo-scale: {error}")
    sets = {}
    if scenes > 0:
        sets["generated"] = (generate_scene(seed + i) for i in range(scenes))
    if scene_files is not None:
        files = sorted(scene_files.glob("*.json"))
        if not files:
            _fail(f"--scene-files {scene_files}: no *.json scene files there")
        try:
            sets["scene_files"] = [load_scene(f) for f in files]
        except SceneError as error:
            _fail(str(error))
    if not sets:
        _fail("nothing to check: give --scenes N > 0 or --scene-files DIR")
    console = Console(stderr=True)
    with console.status("rendering views…") as status:
        result = run_check(
            sets,
            views_per_scene=views,
            seed=seed,
            camera=CameraModel(width=width, height=height),
            stereo=stereo,
            progress=lambda text: status.update(f"done {text}"),
        )
    result["resolution"] = [width, height]
    result["stereo_scale"] = stereo_scale
    if json_out:
        sys.stdout.write(json.dumps(result) + "\n")
    else:
        for name, summary in result["sets"].items():
            console.print(
                f"[bold]{name}[/]: {summary['n_scenes']} scenes, {summary['n_views']} views"
            )
            for material, entry in summary["materials"].items():
                console.print(f"  {material:9s} {json.dumps(entry)}")
            console.print(f"  diffuse median rel error {summary['diffuse_median_rel_error']}")
            console.print(f"  glare invalid fraction {summary['glare_invalid_fraction']}")
            console.print(f"  acceptance {summary['acceptance']}")
    if not result["passed"]:
        raise typer.Exit(1)


def register(app: typer.Typer) -> None:
    """Add scene, render and check to the `trustnav sim` group."""
    app.command("scene")(scene_command)
    app.command("render")(render_command)
    app.command("check")(check_command)
