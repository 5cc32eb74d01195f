"""`trustnav service sim_camera`: renders camera frames from the vehicle's state at a fixed rate."""

import time
from pathlib import Path
from typing import Annotated

import typer


def _fail(message: str) -> typer.Exit:
    typer.echo(f"error: {message}", err=True)
    return typer.Exit(2)


def camera_service(
    scene: Annotated[
        Path | None, typer.Option("--scene", help="scene JSON (default: generated from --seed)")
    ] = None,
    seed: Annotated[int, typer.Option("--seed", help="scene seed when no --scene is given")] = 0,
    rate: Annotated[
        float | None, typer.Option("--rate", help="[Hz] frame rate (default 15)")
    ] = None,
    width: Annotated[
        int | None, typer.Option("--width", help="[px] image width (default 320)")
    ] = None,
    height: Annotated[
        int | None, typer.Option("--height", help="[px] image height (default 240)")
    ] = None,
    config: Annotated[
        Path | None, typer.Option("--config", help="JSON/TOML settings, with a [bus] table")
    ] = None,
    namespace: Annotated[
        list[str] | None, typer.Option("--namespace", "-n", help="vehicle namespace")
    ] = None,
) -> None:
    """Render RgbdFrames (RGB, stereo depth, intrinsics, pose at capture) from the simulated
    vehicle's pose (vehicle/state) and publish them on camera/rgbd, as a camera driver would."""
    from pydantic import Field
    from pydantic_settings import SettingsConfigDict

    from trustnav_bus import Node, ServiceSettings, SettingsError
    from trustnav_schemas import keys
    from trustnav_sim.camera import CameraModel
    from trustnav_sim.scene import SceneError, generate_scene, load_scene
    from trustnav_sim.sim_camera import CameraMount, SimCamera

    class SimCameraSettings(ServiceSettings):
        model_config = SettingsConfigDict(
            env_prefix="TRUSTNAV_SIM_CAMERA_", extra="forbid", env_nested_delimiter="__"
        )
        scene: Path | None = Field(default=None, description="scene JSON file")
        seed: int = Field(default=0, ge=0, description="seed of the generated scene without a file")
        rate_hz: float = Field(default=15.0, gt=0, le=60, description="[Hz] frame rate")
        width: int = Field(default=320, ge=16, description="[px]")
        height: int = Field(default=240, ge=16, description="[px]")
        pitch_down_deg: float = Field(
            default=8.0, description="[deg] camera tilt below the body x axis"
        )

    try:
        settings = SimCameraSettings.load(
            config,
            scene=scene,
            seed=seed or None,
            rate_hz=rate,
            width=width,
            height=height,
            bus={"namespaces": namespace or None},
        )
        world = load_scene(settings.scene) if settings.scene else generate_scene(settings.seed)
        cameras = {
            ns: SimCamera(
                world,
                camera=CameraModel(width=settings.width, height=settings.height),
                mount=CameraMount(pitch_down_deg=settings.pitch_down_deg),
            )
            for ns in settings.bus.namespaces
        }
    except (SettingsError, SceneError) as error:
        raise _fail(str(error)) from None
    except (ValueError, OSError) as error:
        raise _fail(f"cannot start the simulated camera: {error}") from None
    period = 1.0 / settings.rate_hz
    with Node("sim_camera", settings.bus) as node:
        node.stats.note("scene", world.name)
        states = {ns: node.subscribe_latest(keys.VEHICLE_STATE.at(ns)) for ns in cameras}
        publishers = {ns: node.publisher(keys.CAMERA_RGBD.at(ns)) for ns in cameras}
        latest = dict.fromkeys(cameras)
        frame_ids = dict.fromkeys(cameras, 0)
        next_time = time.monotonic()
        while node.running:
            for ns, camera in cameras.items():
                state = states[ns].get(timeout=0.0)
                latest[ns] = state or latest[ns]
                if latest[ns] is None:
                    continue
                started = time.perf_counter()
                try:
                    frame = camera.frame(latest[ns], frame_ids[ns], time.time_ns())
                except ValueError as error:
                    node.report_error("render", str(error))
                    continue
                publishers[ns].put(frame)
                frame_ids[ns] += 1
                node.stats.latency("render_ms").observe((time.perf_counter() - started) * 1e3)
            next_time += period
            delay = next_time - time.monotonic()
            if delay < 0:
                node.stats.count("frames_late")
                next_time = time.monotonic()
            elif node.wait(delay):
                break
