"""`trustnav service realsense_camera`: an Intel RealSense D455 publishing RgbdFrames on camera/rgbd.

Imports nothing heavy at module level; pyrealsense2 is loaded when the service starts and its absence
is reported with the extra to install.
"""

import logging
import time
from pathlib import Path
from typing import Annotated

import typer

log = logging.getLogger(__name__)


def _fail(message: str) -> typer.Exit:
    """Print ``error: message`` as one line on stderr; the Exit (status 2) to raise."""
    typer.echo(f"error: {message}", err=True)
    return typer.Exit(2)


def realsense_service(
    serial: Annotated[
        str | None, typer.Option("--serial", help="device serial number (default: first found)")
    ] = None,
    width: Annotated[
        int | None, typer.Option("--width", help="[px] stream width (default 640)")
    ] = None,
    height: Annotated[
        int | None, typer.Option("--height", help="[px] stream height (default 480)")
    ] = None,
    fps: Annotated[
        int | None, typer.Option("--fps", help="[Hz] stream rate: 5, 15, 30 or 60 (default 30)")
    ] = None,
    align_to: Annotated[
        str | None,
        typer.Option("--align-to", help="'color' (default: depth in colour geometry) or 'depth'"),
    ] = None,
    config: Annotated[
        Path | None,
        typer.Option("--config", help="JSON/TOML settings: serial, mount, ... and a [bus] table"),
    ] = None,
    namespace: Annotated[
        str | None,
        typer.Option("--namespace", "-n", help="vehicle namespace (one camera, one vehicle)"),
    ] = None,
) -> None:
    """Publish aligned colour + depth from a RealSense D455 as RgbdFrames on camera/rgbd, posed
    with the newest vehicle/state and the configured camera mount (needs the [realsense] extra)."""
    from trustnav_bus import Node, SettingsError
    from trustnav_camera.clock import FrameClock
    from trustnav_camera.convert import rgbd_from_realsense
    from trustnav_camera.realsense import CameraUnavailable, RealSenseCamera
    from trustnav_camera.settings import RealSenseSettings
    from trustnav_schemas import keys

    try:
        settings = RealSenseSettings.load(
            config,
            serial=serial,
            width=width,
            height=height,
            fps=fps,
            align_to=align_to,
            bus={"namespaces": [namespace] if namespace else None},
        )
    except SettingsError as error:
        raise _fail(str(error)) from None
    if len(settings.bus.namespaces) != 1:
        raise _fail(f"a camera belongs to one vehicle; got namespaces {settings.bus.namespaces}")
    ns = settings.bus.namespaces[0]
    try:
        camera = RealSenseCamera(
            settings.serial, settings.width, settings.height, settings.fps, settings.align_to
        )
    except CameraUnavailable as error:
        typer.secho(f"realsense_camera: {error}", err=True, fg="red")
        raise typer.Exit(1) from None

    clock = FrameClock()
    max_age_ns = round(settings.max_pose_age_s * 1e9)
    frame_id = failures = 0
    try:
        with Node("realsense_camera", settings.bus) as node:
            for name, value in camera.description.items():
                node.stats.note(name, value)
            states = node.subscribe_latest(keys.VEHICLE_STATE.at(ns))
            publisher = node.publisher(keys.CAMERA_RGBD.at(ns))
            state = None
            while node.running:
                try:
                    pair = camera.read(settings.frame_timeout_s)
                except RuntimeError as error:
                    node.report_error("camera", str(error))
                    failures += 1
                    if failures >= settings.max_read_failures:
                        log.error("%d reads failed in a row (%s): giving up", failures, error)
                        raise typer.Exit(1) from None
                    continue
                failures = 0
                state = states.get(timeout=0.0) or state
                if state is None:
                    node.stats.count("frames_without_pose")
                    continue
                try:
                    stamp_ns = clock.to_epoch_ns(
                        pair.timestamp_ms, pair.timestamp_domain, pair.arrival_ns
                    )
                    if abs(stamp_ns - state.stamp_ns) > max_age_ns:
                        node.stats.count("frames_stale_pose")
                        continue
                    started = time.perf_counter()
                    frame = rgbd_from_realsense(
                        pair.depth,
                        pair.depth_scale_m,
                        pair.color,
                        pair.color_format,
                        pair.intrinsics,
                        state.pose,
                        settings.mount,
                        stamp_ns,
                        frame_id,
                        settings.camera,
                        settings.depth_format,
                    )
                except ValueError as error:
                    node.report_error("convert", str(error))
                    continue
                del pair  # hand the SDK buffers back before publishing
                publisher.put(frame)
                frame_id += 1
                node.stats.latency("convert_ms").observe((time.perf_counter() - started) * 1e3)
                node.stats.latency("capture_to_publish_ms").observe(
                    (time.time_ns() - stamp_ns) / 1e6
                )
    finally:
        camera.close()
