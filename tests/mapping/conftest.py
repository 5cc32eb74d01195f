"""Shared helpers of the mapping tests: a box world and a camera that looks around in it."""

import numpy as np
import pytest

from trustnav_mapping.synthetic import BoxWorld, intrinsics_for, look_at

WIDTH, HEIGHT = 160, 120


@pytest.fixture
def room() -> BoxWorld:
    return BoxWorld.room()


def render_view(world: BoxWorld, position, target, width: int = WIDTH, height: int = HEIGHT):
    """(depth, reliability, intrinsics, T_world_camera) of a camera at position looking at target."""
    K = intrinsics_for(width, height)
    T = look_at(np.asarray(position, float), np.asarray(target, float))
    depth, reliability = world.render(K, height, width, T)
    return depth, reliability, K, T


@pytest.fixture
def view():
    return render_view
