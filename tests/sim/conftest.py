"""Small hand-made scenes and a small camera shared by the sim world tests."""

import pytest

from trustnav_sim.camera import CameraModel
from trustnav_sim.scene import Box, Light, Scene


def room_with(*boxes: Box, name: str = "test_room") -> Scene:
    """A 7 x 8 x 3 m room (x from -1 to 6) with a thick textured wall whose face is at x = 3 m,
    lit from above, plus ``boxes``."""
    wall = Box(center=(3.25, 0.0, 1.5), size=(0.5, 8.0, 3.0), material="diffuse")
    return Scene(
        name=name,
        bounds=((-1.0, -4.0, 0.0), (6.0, 4.0, 3.0)),
        boxes=[wall, *boxes],
        lights=[Light(position=(1.0, 0.0, 2.8), intensity=4.0)],
    )


@pytest.fixture
def small_camera() -> CameraModel:
    return CameraModel(width=160, height=120)


@pytest.fixture
def wall_scene() -> Scene:
    return room_with()


@pytest.fixture
def glass_scene() -> Scene:
    pane = Box(center=(1.5, 0.0, 1.5), size=(0.02, 6.0, 2.8), material="glass")
    return room_with(pane, name="glass_room")


@pytest.fixture
def mirror_scene() -> Scene:
    mirror = Box(center=(2.0, 0.0, 1.5), size=(0.02, 6.0, 2.8), material="mirror")
    return room_with(mirror, name="mirror_room")


@pytest.fixture
def emitter_scene() -> Scene:
    panel = Box(center=(2.9, 0.0, 1.5), size=(0.05, 6.0, 2.8), material="emitter")
    return room_with(panel, name="emitter_room")
