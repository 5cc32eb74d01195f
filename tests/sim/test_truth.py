"""The true signed distance field on scenes small enough to know the answer by hand."""

import math

import numpy as np
import pytest

from trustnav_sim.scene import Box, Scene, generate_scene
from trustnav_sim.truth import TrueDistanceField


def one_box(material: str = "diffuse", yaw: float = 0.0) -> Scene:
    return Scene(
        name="one_box",
        bounds=((0.0, 0.0, 0.0), (10.0, 10.0, 4.0)),
        boxes=[Box(center=(5.0, 5.0, 1.0), size=(2.0, 2.0, 2.0), yaw=yaw, material=material)],
        lights=[],
    )


@pytest.mark.parametrize("material", ["diffuse", "glass", "mirror"])
def test_values_and_sign(material):
    field = TrueDistanceField(one_box(material))
    points = np.array(
        [
            [5.0, 5.0, 1.0],  # box centre: 1 m inside
            [7.0, 5.0, 1.0],  # 1 m off the +x face
            [5.0, 5.0, 3.5],  # ceiling 0.5 m above, box top 1.5 m below
            [1.0, 1.0, 2.0],  # 1 m from two walls
            [7.0, 7.0, 1.5],  # diagonal to a vertical edge (floor 1.5 m)
            [11.0, 5.0, 1.0],  # outside the room: inside the wall solid
        ]
    )
    d = field.distance(points)
    assert d.dtype == np.float32 and d.shape == (6,)
    np.testing.assert_allclose(d, [-1.0, 1.0, 0.5, 1.0, math.sqrt(2.0), -1.0], atol=1e-5)


def test_yaw_is_respected():
    field = TrueDistanceField(one_box(yaw=math.pi / 4))
    # The corner of the rotated square points along +x, sqrt(2) from the centre.
    d = field.distance(np.array([[5.0 + math.sqrt(2.0) + 0.5, 5.0, 1.0]]))
    assert d[0] == pytest.approx(0.5, abs=1e-5)


def test_gradient_points_away_from_geometry():
    field = TrueDistanceField(one_box())
    g = field.gradient(np.array([[7.0, 5.0, 1.5], [5.0, 5.0, 3.7]]))
    np.testing.assert_allclose(g[0], [1.0, 0.0, 0.0], atol=1e-3)
    np.testing.assert_allclose(g[1], [0.0, 0.0, -1.0], atol=1e-3)


def test_grid_matches_point_queries_and_index_order():
    field = TrueDistanceField(one_box())
    origin, res = (0.5, 1.0, 0.25), 0.5
    grid = field.grid(origin, res, (18, 10, 6))
    assert grid.shape == (18, 10, 6) and grid.dtype == np.float32
    ix, iy, iz = 13, 8, 1
    point = np.array([[origin[0] + ix * res, origin[1] + iy * res, origin[2] + iz * res]])
    assert grid[ix, iy, iz] == pytest.approx(field.distance(point)[0])


def test_spatial_grouping_is_exact_on_a_generated_scene():
    scene = generate_scene(2)
    field = TrueDistanceField(scene)
    rng = np.random.default_rng(0)
    lo, hi = scene.bounds_array
    points = rng.uniform(lo - 0.5, hi + 0.5, (3000, 3))
    brute = np.minimum(field._room(points), field._boxes(points, np.arange(len(scene.boxes))))
    np.testing.assert_allclose(field.distance(points), brute, atol=1e-5)


def test_rejects_bad_points():
    field = TrueDistanceField(one_box())
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        field.distance(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="finite"):
        field.distance(np.array([[np.nan, 0.0, 0.0]]))


def test_grid_is_exactly_the_point_distance_on_a_generated_scene():
    scene = generate_scene(3)
    field = TrueDistanceField(scene, cell_m=0.8)
    lo, hi = scene.bounds_array
    origin, res = lo - 0.3, 0.23  # blocks straddle the walls and cut boxes anywhere
    shape = tuple(int(n) for n in np.ceil((hi - lo + 0.6) / res))
    grid = field.grid(origin, res, shape)
    axes = [origin[i] + np.arange(n) * res for i, n in enumerate(shape)]
    points = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    np.testing.assert_allclose(grid.reshape(-1), field.distance(points), atol=1e-6)
    assert (grid < 0).any() and (grid > 0.5).any()


def test_grid_rejects_bad_arguments():
    field = TrueDistanceField(one_box())
    with pytest.raises(ValueError, match="resolution"):
        field.grid((0.0, 0.0, 0.0), 0.0, (2, 2, 2))
    with pytest.raises(ValueError, match="shape"):
        field.grid((0.0, 0.0, 0.0), 0.1, (2, 0, 2))
    with pytest.raises(ValueError, match="origin"):
        field.grid((0.0, np.nan, 0.0), 0.1, (2, 2, 2))
