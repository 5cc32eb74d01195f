"""Every message type round-trips through both codecs, and validation refuses what is wrong."""

import json

import numpy as np
import pytest

from trustnav_schemas import codec
from trustnav_schemas.geometry import Intrinsics, Pose
from trustnav_schemas.messages import (
    MESSAGE_TYPES,
    EsdfMap,
    ReliabilityMap,
    RgbdFrame,
    Trajectory,
    VehicleCommand,
    VehicleState,
)


def _equal(a, b) -> bool:
    if isinstance(a, np.ndarray):
        return (
            isinstance(b, np.ndarray)
            and a.dtype == b.dtype
            and np.array_equal(a, b, equal_nan=True)
        )
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_equal(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple):
        return len(a) == len(b) and all(_equal(x, y) for x, y in zip(a, b, strict=True))
    return a == b


@pytest.mark.parametrize("name", sorted(MESSAGE_TYPES))
def test_binary_round_trip(name):
    cls = MESSAGE_TYPES[name]
    message = cls.example()
    decoded = codec.decode(codec.encode(message), cls)
    assert type(decoded) is cls
    assert _equal(decoded.model_dump(), message.model_dump())


@pytest.mark.parametrize("name", sorted(MESSAGE_TYPES))
def test_json_round_trip(name):
    cls = MESSAGE_TYPES[name]
    message = cls.example()
    decoded = codec.from_json(codec.to_json(message), cls)
    assert _equal(decoded.model_dump(), message.model_dump())


def test_arrays_travel_as_raw_bytes_not_lists():
    frame = RgbdFrame.example(width=64, height=48)
    payload = codec.encode(frame)
    raw = frame.rgb.nbytes + frame.depth.nbytes
    assert raw < len(payload) < raw + 1024


def test_json_depth_keeps_nan():
    frame = RgbdFrame.example()
    depth = frame.depth.copy()
    depth[0, 0] = np.nan
    frame = frame.model_copy(update={"depth": depth})
    back = codec.from_json(codec.to_json(frame), RgbdFrame)
    assert np.isnan(back.depth[0, 0]) and back.depth.dtype == np.float32


def test_uint16_depth_converts_with_scale_and_zero_invalid():
    frame = RgbdFrame.example()
    depth = np.full(frame.depth.shape, 2500, dtype=np.uint16)
    depth[1, 1] = 0
    frame = RgbdFrame.model_validate({**frame.model_dump(), "depth": depth, "depth_scale_m": 0.001})
    metres = frame.depth_m()
    assert (
        metres.dtype == np.float32 and np.isnan(metres[1, 1]) and metres[0, 0] == pytest.approx(2.5)
    )


def test_wrong_dtype_is_refused_without_silent_cast():
    data = RgbdFrame.example().model_dump()
    data["rgb"] = data["rgb"].astype(np.float32)
    with pytest.raises(ValueError, match="expected dtype uint8, got float32"):
        RgbdFrame.model_validate(data)


def test_shape_mismatch_between_rgb_and_depth_is_refused():
    data = RgbdFrame.example().model_dump()
    data["depth"] = np.zeros((3, 3), dtype=np.float32)
    with pytest.raises(ValueError, match="depth shape"):
        RgbdFrame.model_validate(data)


def test_intrinsics_must_match_image_size():
    data = RgbdFrame.example().model_dump()
    data["intrinsics"] = Intrinsics(width=640, height=480, fx=1, fy=1, cx=1, cy=1)
    with pytest.raises(ValueError, match="intrinsics are for 640x480"):
        RgbdFrame.model_validate(data)


def test_non_unit_quaternion_is_refused():
    with pytest.raises(ValueError, match="unit norm"):
        Pose(position=(0, 0, 0), orientation=(1.0, 1.0, 0.0, 0.0))


def test_nan_waypoint_is_refused():
    data = Trajectory.example().model_dump()
    data["waypoints"] = data["waypoints"].copy()
    data["waypoints"][3, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        Trajectory.model_validate(data)


def test_nan_position_is_refused():
    data = VehicleState.example().model_dump()
    data["velocity"] = (float("nan"), 0.0, 0.0)
    with pytest.raises(ValueError):
        VehicleState.model_validate(data)


def test_trajectory_candidates_need_costs_and_a_valid_choice():
    data = Trajectory.example().model_dump()
    data["chosen"] = 3
    with pytest.raises(ValueError, match="chosen index"):
        Trajectory.model_validate(data)


def test_token_count_must_match_grid():
    data = ReliabilityMap.example().model_dump()
    data["image_token_grid"] = (2, 2)
    with pytest.raises(ValueError, match="image_tokens has 2 tokens"):
        ReliabilityMap.model_validate(data)


def test_reliability_map_camera_geometry_fits_the_map():
    example = ReliabilityMap.example()
    rotation = example.T_world_camera.matrix()[:3, :3]
    assert np.allclose(rotation[:, 2], [1, 0, 0]) and np.allclose(rotation[:, 1], [0, 0, -1])
    data = example.model_dump()
    data["intrinsics"] = {**data["intrinsics"], "width": 16}
    with pytest.raises(ValueError, match="intrinsics are for 16x6 px, the reliability map is 8x6"):
        ReliabilityMap.model_validate(data)
    data = example.model_dump()
    data["T_world_camera"] = None
    with pytest.raises(ValueError, match="must be given together"):
        ReliabilityMap.model_validate(data)


def test_esdf_layers_must_agree():
    data = EsdfMap.example().model_dump()
    data["soft"] = np.zeros((2, 2, 2), dtype=np.float16)
    with pytest.raises(ValueError, match="layer shapes differ"):
        EsdfMap.model_validate(data)


def test_takeoff_needs_altitude():
    with pytest.raises(ValueError, match="altitude"):
        VehicleCommand(stamp_ns=0, command_id=1, action="takeoff")


def test_unknown_field_is_refused_by_name():
    data = json.loads(codec.to_json(VehicleCommand.example()))
    data["speed"] = 3
    with pytest.raises(codec.DecodeError, match="speed"):
        codec.from_json(json.dumps(data), VehicleCommand)


def test_pose_matrix_round_trip():
    pose = Pose(position=(1.0, -2.0, 0.5), orientation=(0.5, -0.5, 0.5, -0.5))
    back = Pose.from_matrix(pose.matrix())
    assert np.allclose(back.position, pose.position) and np.allclose(
        back.orientation, pose.orientation
    )
    # camera optical z (forward) points along world +x for this orientation
    assert np.allclose(pose.matrix()[:3, :3] @ [0, 0, 1], [1, 0, 0], atol=1e-9)
