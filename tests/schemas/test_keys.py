"""Key expressions come from Topic constants bound to their types; parsing inverts them."""

import pytest

from trustnav_schemas import keys
from trustnav_schemas.messages import MESSAGE_TYPES, RgbdFrame, ServiceStatus


def test_topic_at_namespace():
    key = keys.CAMERA_RGBD.at("uav1")
    assert key.expr == "trustnav/uav1/camera/rgbd" and key.type is RgbdFrame


@pytest.mark.parametrize("stream", sorted(keys.TOPICS))
def test_resolve_inverts_at(stream):
    topic = keys.TOPICS[stream]
    key = keys.resolve(topic.at("uav7").expr)
    assert key.type is topic.type and key.namespace == "uav7"
    assert topic.type.schema_name in MESSAGE_TYPES
    if topic.reply is not None:
        assert topic.reply.schema_name in MESSAGE_TYPES


def test_status_and_health_keys():
    assert keys.resolve("trustnav/uav1/status/mapping/host-1").type is ServiceStatus
    token = keys.health_token("uav1", "mapping", "host-1")
    assert keys.parse_health_token(token) == ("uav1", "mapping", "host-1")
    assert keys.parse_health_token("trustnav/uav1/camera/rgbd") is None


@pytest.mark.parametrize("bad", ["", "uav/1", "uav*", "a b"])
def test_bad_namespace_is_refused(bad):
    with pytest.raises(ValueError, match="namespace"):
        keys.CAMERA_RGBD.at(bad)


def test_unknown_stream_lists_known_ones():
    with pytest.raises(ValueError, match="known streams"):
        keys.resolve("trustnav/uav1/camera/thermal")


def test_one_type_per_stream_and_sensor_streams_are_sensors():
    assert len({t.stream for t in keys.TOPICS.values()}) == len(keys.TOPICS)
    assert keys.CAMERA_RGBD.sensor and keys.VEHICLE_STATE.sensor
    assert not keys.VEHICLE_COMMAND.sensor and not keys.PLANNER_TRAJECTORY.sensor
