"""MCAP writing, reading, recovery and the Foxglove views, on real files."""

import time

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from trustnav.recording.foxglove_view import esdf_obstacle_points, reliability_colours, views
from trustnav.recording.mcapfile import McapRecorder, read, recover
from trustnav_schemas import codec, keys
from trustnav_schemas.messages import EsdfMap, RgbdFrame


def _record_all(path, **kwargs) -> McapRecorder:
    recorder = McapRecorder(path, **kwargs)
    for i in range(3):
        for topic in keys.TOPICS.values():
            message = topic.type.example()
            message = message.model_copy(update={"stamp_ns": message.stamp_ns + i})
            assert recorder.write(topic.at("uav1").expr, codec.encode(message), time.time_ns())
    return recorder


def test_recording_reads_back_with_the_mcap_reader(tmp_path):
    path = tmp_path / "flight.mcap"
    _record_all(path).close()
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        frames = [m for _, c, m in reader.iter_messages(topics=["trustnav/uav1/camera/rgbd"])]
    topics = {c.topic: c for c in summary.channels.values()}
    native = topics["trustnav/uav1/camera/rgbd"]
    assert native.message_encoding == "msgpack"
    assert summary.schemas[native.schema_id].name == "trustnav.RgbdFrame"
    assert summary.schemas[native.schema_id].encoding == "jsonschema"
    assert topics["/uav1/camera/image"].message_encoding == "protobuf"
    assert len(frames) == 3
    decoded = codec.decode(frames[0].data, RgbdFrame)
    assert frames[0].publish_time == decoded.stamp_ns


def test_the_foxglove_channels_decode_with_the_schemas_in_the_file(tmp_path):
    """What Foxglove or Lichtblick does on opening the file: decode each Foxglove channel with the
    protobuf schema foxglove-sdk wrote into it (its Python SDK writes MCAP but reads none, so the
    MCAP project's protobuf decoder stands in for the viewers)."""
    path = tmp_path / "flight.mcap"
    _record_all(path).close()
    with open(path, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        channels = reader.get_summary().channels.values()
        proto = sorted({c.topic for c in channels if c.message_encoding == "protobuf"})
        decoded = {}
        for schema, channel, _, message in reader.iter_decoded_messages(topics=proto):
            decoded.setdefault(channel.topic, (schema.name, message))
    assert set(decoded) == set(proto)
    frame = RgbdFrame.example()
    name, image = decoded["/uav1/camera/image"]
    assert name == "foxglove.RawImage" and image.encoding == "rgb8"
    h, w = frame.rgb.shape[:2]
    assert (image.height, image.width, len(image.data)) == (h, w, h * w * 3)
    name, depth = decoded["/uav1/camera/depth"]
    assert depth.encoding == "32FC1" and len(depth.data) == h * w * 4
    name, transforms = decoded["/tf"]
    assert (
        name == "foxglove.FrameTransforms" and transforms.transforms[0].parent_frame_id == "world"
    )
    name, cloud = decoded["/uav1/mapping/obstacles"]
    assert name == "foxglove.PointCloud" and len(cloud.data) == cloud.point_stride * len(
        esdf_obstacle_points(EsdfMap.example())
    )
    assert decoded["/uav1/planner/trajectories"][0] == "foxglove.SceneUpdate"


def test_invalid_payloads_are_counted_not_written(tmp_path):
    recorder = McapRecorder(tmp_path / "x.mcap")
    assert not recorder.write("trustnav/uav1/camera/rgbd", b"\x93garbage", time.time_ns())
    assert not recorder.write(
        "trustnav/uav1/not/a/stream", codec.encode(RgbdFrame.example()), time.time_ns()
    )
    recorder.close()
    assert sum(recorder.invalid.values()) == 2
    assert read(tmp_path / "x.mcap").messages == []


def test_cut_off_recording_is_recovered(tmp_path):
    path = tmp_path / "cut.mcap"
    recorder = _record_all(path, flush_period_s=0.0)
    recorder.flush()
    flushed = path.stat().st_size
    recorder.close()
    cut = tmp_path / "cut-off.mcap"
    cut.write_bytes(path.read_bytes()[: flushed + 10])  # mid-summary, as a killed writer leaves it
    recording = recover(cut, tmp_path / "recovered.mcap")
    assert recording.truncated
    complete = read(path)
    assert len(recording.messages) == len(complete.messages)
    with open(tmp_path / "recovered.mcap", "rb") as stream:
        assert sum(1 for _ in make_reader(stream).iter_messages()) == len(complete.messages)


def test_a_file_cut_between_two_records_reads_as_cut_off(tmp_path):
    path = tmp_path / "flight.mcap"
    recorder = _record_all(path, flush_period_s=0.0)
    recorder.flush()  # a recorder killed here (or still writing) leaves no footer
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes())
    recorder.close()
    recording = read(cut)
    assert recording.truncated and "cut off" in recording.error
    assert len(recording.messages) == len(read(path).messages)  # everything flushed is there
    assert not read(path).truncated
    header_only = tmp_path / "started.mcap"
    McapRecorder(header_only).flush()
    assert read(header_only).truncated  # a valid start, not yet a recording: no refusal


def test_not_an_mcap_is_refused(tmp_path):
    path = tmp_path / "junk.mcap"
    path.write_bytes(b"hello")
    with pytest.raises(Exception, match="not a readable MCAP"):
        read(path)


def test_esdf_view_shows_obstacle_voxels_in_world_coordinates():
    esdf = EsdfMap.example()
    (view,) = views("trustnav/uav1/mapping/esdf", esdf)
    assert view.message.encode()
    points = esdf_obstacle_points(esdf)
    hard = points[points[:, 3] == 1.0]
    assert len(hard) == 4 * 2  # the example's ix = 0 slab
    assert np.allclose(hard[:, 0], esdf.origin[0])


def test_heatmap_is_red_where_unreliable():
    colours = reliability_colours(np.array([[0, 255]], dtype=np.uint8))
    assert colours[0, 0, 0] > 200 and colours[0, 0, 1] < 30
    assert colours[0, 1, 1] > 200 and colours[0, 1, 0] < 30
