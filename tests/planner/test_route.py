"""Sub-goals along a route around the known obstacles."""

import numpy as np
from scipy.ndimage import distance_transform_edt

from trustnav_planner.route import height_first, route_subgoal

RES = 0.1
ORIGIN = (0.0, 0.0, 0.0)


def _room(wall_x: float | None = None, gap: tuple[float, float] | None = None) -> np.ndarray:
    """8 x 8 x 3 m, optionally a 0.3 m wall at x = wall_x with an opening over y in ``gap``:
    the distance to the wall [m] per voxel (capped at 2 m), as the mapping's hard layer."""
    solid = np.zeros((80, 80, 30), bool)
    if wall_x is not None:
        i = round(wall_x / RES)
        solid[i - 1 : i + 2] = True
        if gap is not None:
            j0, j1 = (round(v / RES) for v in gap)
            solid[i - 1 : i + 2, j0:j1] = False
    if not solid.any():
        return np.full(solid.shape, 2.0, np.float32)
    return np.minimum(distance_transform_edt(~solid) * RES, 2.0).astype(np.float32)


def test_open_space_keeps_the_straight_sub_goal() -> None:
    start, goal = np.array([1.0, 4.0, 1.5]), np.array([7.0, 4.0, 1.5])
    route = route_subgoal(_room(), ORIGIN, RES, start, goal, 0.3, 3.5)
    assert route is not None and route.reaches_goal and not route.detour
    np.testing.assert_allclose(route.subgoal, [4.5, 4.0, 1.5], atol=0.15)


def test_a_wall_is_passed_through_its_opening() -> None:
    start, goal = np.array([1.0, 2.0, 1.5]), np.array([7.0, 2.0, 1.5])
    hard = _room(wall_x=4.0, gap=(6.0, 7.5))  # the opening is 4-5 m to the side
    route = route_subgoal(hard, ORIGIN, RES, start, goal, 0.3, 3.5)
    assert route.reaches_goal and route.detour
    assert route.subgoal[1] > 3.0  # heads for the opening, not the wall ahead
    assert route.length_m > 6.5  # longer than the straight 6 m


def test_an_unreachable_goal_keeps_the_straight_sub_goal() -> None:
    start, goal = np.array([1.0, 2.0, 1.5]), np.array([7.0, 2.0, 1.5])
    route = route_subgoal(_room(wall_x=4.0), ORIGIN, RES, start, goal, 0.3, 10.0)
    # no way round: no detour either, the straight sub-goal stays (the planner's costs and the
    # gateway keep the vehicle out of the wall)
    assert not route.reaches_goal and not route.detour
    np.testing.assert_allclose(route.subgoal, goal)


def test_beyond_the_grid_the_route_leaves_through_the_border_and_vehicle_can_escape() -> None:
    start, goal = np.array([1.0, 4.0, 1.5]), np.array([20.0, 4.0, 1.5])
    hard = _room()
    hard[8:13, 38:43] = -0.1  # the vehicle sits inside a (virtual) obstacle
    route = route_subgoal(hard, ORIGIN, RES, start, goal, 0.3, 3.5)
    assert route.reaches_goal
    np.testing.assert_allclose(route.subgoal[:2], [4.5, 4.0], atol=0.3)
    assert route_subgoal(hard, ORIGIN, RES, np.array([-5.0, 0, 1.5]), goal, 0.3, 3.5) is None


def test_a_goal_beyond_the_grid_is_not_reached_out_of_the_back_of_the_grid() -> None:
    # A wall across the whole grid between the vehicle and a goal beyond its east border: leaving
    # through the west, north or south border, the straight rest to the goal would cross the wall.
    start, goal = np.array([1.0, 4.0, 1.5]), np.array([20.0, 4.0, 1.5])
    route = route_subgoal(_room(wall_x=4.0), ORIGIN, RES, start, goal, 0.3, 3.5)
    assert not route.reaches_goal and not route.detour
    # with an opening the way east is found
    route = route_subgoal(_room(wall_x=4.0, gap=(6.0, 7.5)), ORIGIN, RES, start, goal, 0.3, 3.5)
    assert route.reaches_goal and route.detour and route.subgoal[1] > 4.5
    # a goal beyond both the east and the north border may be left towards through either
    north_east = np.array([20.0, 30.0, 1.5])
    route = route_subgoal(_room(wall_x=4.0), ORIGIN, RES, start, north_east, 0.3, 3.5)
    assert route.reaches_goal and route.subgoal[1] > 5.0


def test_a_doorway_under_a_lintel_is_routed_at_the_goals_height() -> None:
    # A wall at x = 4 m with a doorway over y 3-5 m that is open only below 2 m (a lintel above).
    solid = np.zeros((80, 80, 30), bool)
    solid[39:42] = True
    solid[39:42, 30:50, :20] = False
    hard = np.minimum(distance_transform_edt(~solid) * RES, 2.0).astype(np.float32)
    high, goal = np.array([1.0, 4.0, 2.4]), np.array([7.0, 4.0, 1.2])
    route = route_subgoal(hard, ORIGIN, RES, high, goal, 0.3, 3.5)
    # At the vehicle's 2.4 m the lintel closes the way; at the goal's 1.2 m it is open.
    assert route.reaches_goal and route.detour
    # the height first: 1.2 m down, the rest of the 3.5 m along the route
    along = float(np.sqrt(3.5**2 - 1.2**2))
    np.testing.assert_allclose(route.subgoal, [1.0 + along, 4.0, 1.2], atol=0.15)
    # A vehicle already at the doorway's height keeps its own height's route.
    level = route_subgoal(hard, ORIGIN, RES, np.array([1.0, 4.0, 1.1]), goal, 0.3, 3.5)
    assert level.reaches_goal and not level.detour
    # With no way at either height the sub-goal stays the straight one.
    solid[39:42, 30:50, :20] = True
    closed = np.minimum(distance_transform_edt(~solid) * RES, 2.0).astype(np.float32)
    assert not route_subgoal(closed, ORIGIN, RES, high, goal, 0.3, 3.5).reaches_goal


def test_a_far_goal_makes_its_height_difference_first() -> None:
    # 0.7 m below, 12 m ahead: the whole 0.7 m within the 3.5 m sub-goal
    sub = height_first(np.array([12.0, 0.0, -0.7]), 3.5)
    np.testing.assert_allclose(sub, [np.sqrt(3.5**2 - 0.7**2), 0.0, -0.7])
    # a near goal is its own sub-goal; a climb beyond the reach is capped at it
    np.testing.assert_allclose(height_first(np.array([1.0, 1.0, 0.5]), 3.5), [1.0, 1.0, 0.5])
    np.testing.assert_allclose(height_first(np.array([0.0, 10.0, 9.0]), 3.5), [0.0, 0.0, 3.5])
    np.testing.assert_allclose(height_first(np.array([1e300, 0.0, 0.0]), 3.5), [3.5, 0.0, 0.0])
