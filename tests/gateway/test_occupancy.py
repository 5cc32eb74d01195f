"""The occupied-voxel check on its own: voxel lookup and axis order, what counts as occupied, the
escape from an obstacle the vehicle sits in."""

import numpy as np
import pytest

from trustnav_gateway.occupancy import OccupancyGrid, first_occupied, segment_points

from .conftest import MAP_ORIGIN, MAP_RESOLUTION, cell, esdf_map, wall_x

T0 = 1_000_000_000_000


def grid_with(voxels, free=1.0):
    return OccupancyGrid.from_map(esdf_map(T0, voxels, free=free))


def centre(ix, iy, iz):
    return np.asarray(MAP_ORIGIN) + MAP_RESOLUTION * np.array([ix, iy, iz])


def test_a_point_reads_the_voxel_whose_cell_contains_it_in_x_y_z_order():
    grid = grid_with([((3, 1, 2), -0.5), ((1, 3, 2), -0.7)])
    c = centre(3, 1, 2)
    offsets = np.array([[0.0, 0.0, 0.0], [0.04, -0.04, 0.04], [0.06, 0.0, 0.0]])
    points = [*(c + offsets), centre(1, 3, 2), centre(2, 1, 3)]
    distance, inside = grid.distances(np.array(points))
    assert inside.all()
    assert distance == pytest.approx([-0.5, -0.5, 1.0, -0.7, 1.0], abs=1e-3)


def test_outside_the_grid_is_unknown_not_occupied():
    grid = grid_with([], free=-1.0)  # everything inside is occupied
    below = np.array(MAP_ORIGIN) - [0.0, 0.0, 0.06]  # just past the half voxel of layer 0
    far = np.array([50.0, 0.0, 1.0])
    distance, inside = grid.distances(np.array([below, far, np.array(MAP_ORIGIN) + 0.04]))
    assert inside.tolist() == [False, False, True]
    assert np.isnan(distance[:2]).all() and distance[2] == pytest.approx(-1.0)
    assert first_occupied(grid, np.array([below, far])) is None


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_non_finite_voxels_count_as_occupied(value):
    grid = grid_with([((cell(1.0), slice(None), slice(None)), value)])
    hit = first_occupied(grid, segment_points((0.0, 0.0, 1.5), (2.0, 0.0, 1.5), 0.05))
    assert hit is not None and 0.95 <= hit.position[0] <= 1.05
    assert "non-finite" in hit.describe_distance(0.0)


def test_the_obstacle_surface_reads_zero_and_is_occupied_at_zero_clearance():
    # The mapping gives an obstacle's outer voxels exactly 0: "at or below" the clearance.
    grid = grid_with([(wall_x(1.0), 0.0)])
    line = segment_points((0.0, 0.0, 1.5), (2.0, 0.0, 1.5), 0.05)
    hit = first_occupied(grid, line, clearance_m=0.0)
    assert hit is not None and hit.distance_m == 0.0
    # A clearance only counts below it: free voxels reading 1.0 m pass 0.9 m, not 1.0 m.
    free = grid_with([])
    assert first_occupied(free, line, clearance_m=0.9) is None
    assert first_occupied(free, line, clearance_m=1.0) is not None


def test_only_the_leading_occupied_run_near_the_vehicle_escapes():
    # Occupied from x = -1 to 0.15 (the cells up to x = 0.1): the vehicle at x = 0 sits inside.
    grid = grid_with([(wall_x(-1.0, 0.1), -0.1)])
    here = np.array([0.0, 0.0, 1.5])
    out = segment_points(here, (2.0, 0.0, 1.5), 0.05)
    assert first_occupied(grid, out) is not None  # without the escape it is refused
    assert first_occupied(grid, out, escape_from=here, escape_radius_m=0.2) is None
    # Deeper in: the run goes on past 0.2 m from the vehicle.
    deeper = segment_points(here, (-1.0, 0.0, 1.5), 0.05)
    hit = first_occupied(grid, deeper, escape_from=here, escape_radius_m=0.2)
    assert hit is not None and hit.position[0] < -0.2
    # Out, then back in within the radius: the second entry is refused.
    back = np.vstack([out[:5], out[4::-1]])  # 0 -> 0.2 -> 0
    hit = first_occupied(grid, back, escape_from=here, escape_radius_m=0.2)
    assert hit is not None and hit.index > 4


def test_a_wall_next_to_a_vehicle_in_free_space_is_not_exempt():
    grid = grid_with([(wall_x(0.1), 0.0)])  # one-voxel wall 0.1 m ahead, within the radius
    here = np.array([0.0, 0.0, 1.5])
    line = segment_points(here, (1.0, 0.0, 1.5), 0.05)
    hit = first_occupied(grid, line, escape_from=here, escape_radius_m=0.2)
    assert hit is not None and 0.05 <= hit.position[0] <= 0.15


def test_segment_points_are_at_most_the_spacing_apart_and_keep_both_ends():
    points = segment_points((0.0, 0.0, 0.0), (1.0, 0.3, -0.2), 0.05)
    steps = np.linalg.norm(np.diff(points, axis=0), axis=1)
    assert steps.max() <= 0.05 + 1e-12
    assert np.allclose(points[0], 0.0) and np.allclose(points[-1], (1.0, 0.3, -0.2))
