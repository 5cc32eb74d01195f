"""The shipped Foxglove/Lichtblick layout (docs/foxglove_layout.json) against what the recorder and
dashboard actually emit (trustnav.recording.foxglove_view) for one namespace."""

import json
import re
from pathlib import Path

import pytest

from trustnav_schemas import keys
from trustnav_schemas.messages import (
    EsdfMap,
    Goal,
    ReliabilityMap,
    RgbdFrame,
    SafetyEvent,
    Trajectory,
    VehicleState,
)

LAYOUT = Path(__file__).resolve().parents[2] / "docs" / "foxglove_layout.json"
NS = "uav1"


@pytest.fixture(scope="module")
def layout() -> dict:
    return json.loads(LAYOUT.read_text())


@pytest.fixture(scope="module")
def emitted() -> dict:
    """Foxglove topic -> the Views emitted on it, for an example of each message type."""
    foxglove_view = pytest.importorskip("trustnav.recording.foxglove_view")
    examples = [
        (keys.CAMERA_RGBD, RgbdFrame.example()),
        (keys.RELIABILITY_MAP, ReliabilityMap.example()),
        (keys.MAPPING_ESDF, EsdfMap.example()),
        (keys.PLANNER_TRAJECTORY, Trajectory.example()),
        (keys.PLANNER_GOAL, Goal.example()),
        (keys.VEHICLE_STATE, VehicleState.example()),
        (keys.VEHICLE_SAFETY, SafetyEvent.example()),
    ]
    views = {}
    for topic, message in examples:
        for view in foxglove_view.views(topic.at(NS).expr, message):
            views.setdefault(view.topic, []).append(view)
    return views


def _panels(node) -> list[str]:
    if isinstance(node, str):
        return [node]
    return _panels(node["first"]) + _panels(node["second"])


def _topics(layout: dict) -> set[str]:
    """Every topic a panel reads (3D topic settings, image topics, message paths)."""
    topics = set()
    for panel_id, config in layout["configById"].items():
        topics |= set(config.get("topics", {}))
        image = config.get("imageMode", {})
        topics |= {image[k] for k in ("imageTopic", "calibrationTopic") if k in image}
        paths = [p["value"] for p in config.get("paths", [])]
        paths += [config["topicPath"]] if "topicPath" in config else []
        topics |= {re.match(r"(/[^.\[]+)", path).group(1) for path in paths}
        assert re.fullmatch(r"(3D|Image|Plot|RawMessages)![a-z0-9]+", panel_id), panel_id
    return topics


def test_layout_tree_and_panels_agree(layout) -> None:
    placed = _panels(layout["layout"])
    assert sorted(placed) == sorted(layout["configById"]), "every panel placed exactly once"
    kinds = {panel.split("!")[0] for panel in placed}
    assert {"3D", "Image", "Plot", "RawMessages"} <= kinds


def test_every_topic_in_the_layout_is_emitted(layout, emitted) -> None:
    missing = _topics(layout) - set(emitted)
    assert not missing, f"layout reads topics nothing emits: {sorted(missing)}"


def test_3d_panel_shows_the_world_and_colours_obstacles_by_layer(layout, emitted) -> None:
    panel = layout["configById"]["3D!trustnav"]
    assert panel["followTf"] == "world"
    obstacles = panel["topics"][f"/{NS}/mapping/obstacles"]
    # foxglove-sdk messages expose only encode(); their repr lists the fields.
    cloud = repr(emitted[f"/{NS}/mapping/obstacles"][0].message)
    fields = set(re.findall(r'PackedElementField \{ name: "(\w+)"', cloud))
    assert obstacles["colorField"] in fields and obstacles["colorField"] == "layer"
    assert (obstacles["minValue"], obstacles["maxValue"]) == (1, 2)  # hard = 1, soft = 2
    for topic in (f"/{NS}/planner/trajectories", f"/{NS}/planner/goal_marker"):
        assert panel["topics"][topic]["visible"]
    # The frames the panel relies on are published on /tf.
    transforms = " ".join(repr(view.message) for view in emitted["/tf"])
    assert {f"{NS}/camera", f"{NS}/base_link"} <= set(
        re.findall(r'child_frame_id: "([^"]+)"', transforms)
    )
    assert set(re.findall(r'parent_frame_id: "([^"]+)"', transforms)) == {"world"}
