"""The realsense_camera service: settings, the missing-SDK error, and a run as a real process on a
real router with a stand-in pyrealsense2 (tests/camera/fake_sdk; no device is attached here)."""

import math
import os
import subprocess
import sys
import time
from importlib.metadata import entry_points
from pathlib import Path

import numpy as np
import pytest
from testutil import wait_until

from trustnav_bus import Node, SettingsError
from trustnav_camera.mount import CameraMount
from trustnav_camera.settings import RealSenseSettings
from trustnav_schemas import keys
from trustnav_schemas.geometry import Pose
from trustnav_schemas.messages import LinkHealth, RgbdFrame, VehicleState

NS = "uav1"
FAKE_SDK = Path(__file__).parent / "fake_sdk"


def test_entry_point_is_registered() -> None:
    (entry,) = [e for e in entry_points(group="trustnav.services") if e.name == "realsense_camera"]
    assert entry.value == "trustnav_camera.cli:realsense_service"


def test_settings_defaults_environment_and_rejections(monkeypatch, tmp_path) -> None:
    settings = RealSenseSettings.load()
    assert (settings.width, settings.height, settings.fps) == (640, 480, 30)
    assert settings.align_to == "color" and settings.serial is None
    monkeypatch.setenv("TRUSTNAV_REALSENSE_MOUNT__RPY_DEG", "[0, 12.5, 0]")
    monkeypatch.setenv("TRUSTNAV_REALSENSE_SERIAL", "123456789012")
    settings = RealSenseSettings.load()
    assert settings.mount == CameraMount(rpy_deg=(0.0, 12.5, 0.0))
    assert settings.serial == "123456789012"
    config = tmp_path / "camera.toml"
    config.write_text("fps = 25\n")
    with pytest.raises(SettingsError, match=r"camera\.toml.*fps must be one of"):
        RealSenseSettings.load(config)
    config.write_text("[mount]\noffset_m = [0.1, 0.0]\n")
    with pytest.raises(SettingsError, match=r"mount\.offset_m"):
        RealSenseSettings.load(config)


def _service(extra_env: dict[str, str], *args: str) -> subprocess.Popen:
    env = {**os.environ, **extra_env}
    return subprocess.Popen(
        [sys.executable, "-m", "trustnav", "service", "realsense_camera", *args],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def test_missing_pyrealsense2_names_the_extra_to_install() -> None:
    pytest.importorskip("trustnav.cli")
    try:
        import pyrealsense2  # noqa: F401
    except ImportError:
        pass
    else:
        pytest.skip("pyrealsense2 is installed here")
    process = _service({"TRUSTNAV_BUS_CONNECT": '["tcp/127.0.0.1:9"]'})
    _, stderr = process.communicate(timeout=60)
    assert process.returncode == 1
    assert "trustnav-camera[realsense]" in stderr
    assert "Traceback" not in stderr


def _state(stamp_ns: int, pose: Pose) -> VehicleState:
    return VehicleState(
        stamp_ns=stamp_ns,
        pose=pose,
        velocity=(0.0, 0.0, 0.0),
        mode="GUIDED",
        armed=True,
        landed=False,
        link=LinkHealth(
            connected=True, heartbeat_age_s=0.1, messages_received=1, messages_dropped=0
        ),
    )


def _fake_env(router_endpoint: str, **extra: str) -> dict[str, str]:
    return {
        "PYTHONPATH": os.pathsep.join([str(FAKE_SDK), os.environ.get("PYTHONPATH", "")]),
        "TRUSTNAV_BUS_CONNECT": f'["{router_endpoint}"]',
        "TRUSTNAV_BUS_NAMESPACES": f'["{NS}"]',
        **extra,
    }


def test_service_publishes_posed_frames_only_with_a_fresh_pose(router_endpoint, bus_settings):
    pytest.importorskip("trustnav.cli")
    mount = CameraMount(offset_m=(0.1, 0.0, 0.05), rpy_deg=(0.0, 10.0, 0.0))
    env = _fake_env(
        router_endpoint,
        TRUSTNAV_REALSENSE_MOUNT__OFFSET_M="[0.1, 0.0, 0.05]",
        TRUSTNAV_REALSENSE_MOUNT__RPY_DEG="[0, 10, 0]",
    )
    process = _service(env, *("--width", "64", "--height", "48", "--fps", "15"))
    body = Pose(position=(2.0, -1.0, 1.5), orientation=(math.cos(0.4), 0.0, 0.0, math.sin(0.4)))
    try:
        with Node("camera-test", bus_settings("camera-test")) as node:
            frames = node.subscribe_latest(keys.CAMERA_RGBD.at(NS))
            states = node.publisher(keys.VEHICLE_STATE.at(NS))
            # Without a vehicle pose nothing is published.
            assert frames.get(timeout=3.0) is None
            assert process.poll() is None, process.communicate()[1]
            # A stale pose (1 s old) is not used either.
            states.put(_state(time.time_ns() - 1_000_000_000, body))
            assert frames.get(timeout=1.0) is None

            received: list[RgbdFrame] = []

            def fresh_frame() -> bool:
                states.put(_state(time.time_ns(), body))
                frame = frames.get(timeout=0.1)
                if frame is not None:
                    received.append(frame)
                return bool(received)

            assert wait_until(fresh_frame, timeout=15.0), "no RgbdFrame with a fresh pose"
    finally:
        process.terminate()
        _, stderr = process.communicate(timeout=10)
    frame = received[0]
    assert frame.camera == "d455_front"
    assert frame.rgb.shape == (48, 64, 3) and frame.depth.dtype == np.uint16
    assert frame.depth_scale_m == pytest.approx(0.001)
    k = frame.intrinsics
    assert (k.width, k.height, k.fx) == (64, 48, pytest.approx(0.8 * 64))
    # Centre pixel: inverse_brown_conrady barely moves it; colour keeps its channels.
    assert frame.depth[24, 32] == 2000
    assert tuple(frame.rgb[24, 32]) == (32, 24, 7)
    # The fake's zero block stays invalid, and no invalid pixel turned into a measurement.
    assert (frame.depth[:3, :3] == 0).all()
    np.testing.assert_allclose(
        frame.T_world_camera.matrix(), body.matrix() @ mount.T_body_camera(), atol=1e-6
    )
    assert abs(frame.stamp_ns - time.time_ns()) < 30e9, "stamp is not epoch ns"
    assert "Traceback" not in stderr, stderr


def test_service_exits_when_the_camera_stops_delivering(router_endpoint) -> None:
    pytest.importorskip("trustnav.cli")
    env = _fake_env(
        router_endpoint,
        FAKE_RS_FRAMES="3",
        TRUSTNAV_REALSENSE_FRAME_TIMEOUT_S="0.2",
        TRUSTNAV_REALSENSE_MAX_READ_FAILURES="3",
    )
    process = _service(env, *("--width", "32", "--height", "24", "--fps", "30"))
    _, stderr = process.communicate(timeout=60)
    assert process.returncode == 1, stderr
    assert "3 reads failed in a row" in stderr and "Frame didn't arrive" in stderr
