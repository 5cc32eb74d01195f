"""Sub-goals along a route through the known map, so that a far goal behind a wall (or a pane of
glass the map marks) is approached around it instead of straight at it.

The diffusion planner looks 3 s ahead and is steered towards one sub-goal; clipped along the
straight line to a goal behind a large obstacle, that sub-goal lies inside the obstacle and every
candidate heads into it. Here the sub-goal is taken along the cheapest route over the hard layer
at the vehicle's altitude (a 2-D slice: indoor flight keeps its height), with unknown space free
and the space beyond the local grid free. Pure numpy + scikit-image's minimum-cost-path search.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from skimage.graph import MCP_Geometric


@dataclass(frozen=True)
class Route:
    """subgoal: world [m] (3,); length_m: route length from the vehicle to the route's end [m];
    reaches_goal: whether the route ends at the goal or leaves the grid towards it (else it ends
    at the reachable cell nearest the goal: the known map has no way there); detour: whether the
    sub-goal is taken along the route (the straight way is blocked and the route gets around),
    else it is the straight-line one."""

    subgoal: np.ndarray
    length_m: float
    reaches_goal: bool
    detour: bool


def height_first(offset: np.ndarray, max_m: float) -> np.ndarray:
    """The sub-goal offset [m] (3,) for a goal ``offset`` (3,) [m] from the vehicle (z up), at most
    ``max_m`` away: the height difference first (up to max_m), the horizontal way with the
    distance that remains. A vehicle off the requested height then returns to it within one
    sub-goal; clipped along the straight line, it would return in proportion to the way made
    (0.2 m of a 0.7 m error on a 12 m trip), and the plans' momentum would carry it further off.
    A goal within max_m is its own sub-goal."""
    offset = np.asarray(offset, dtype=np.float64)
    scale = float(np.abs(offset).max())
    if scale == 0.0 or scale * float(np.linalg.norm(offset / scale)) <= max_m:
        return offset
    dz = float(np.clip(offset[2], -max_m, max_m))
    reach = math.sqrt(max(max_m**2 - dz**2, 0.0))
    unit_xy = offset[:2] / scale
    norm_xy = float(np.linalg.norm(unit_xy))
    if norm_xy == 0.0:
        return np.array([0.0, 0.0, dz])
    xy = unit_xy / norm_xy * min(scale * norm_xy, reach)
    return np.array([xy[0], xy[1], dz])


def route_subgoal(
    hard: np.ndarray,
    origin: tuple[float, float, float],
    resolution_m: float,
    start: np.ndarray,
    goal: np.ndarray,
    radius_m: float,
    max_subgoal_m: float,
    escape_m: float = 0.3,
    height_first_subgoal: bool = True,
) -> Route | None:
    """The point ``max_subgoal_m`` along the cheapest route from ``start`` to ``goal`` (world, [m])
    around the hard layer's obstacles (signed distance (X, Y, Z) [m], voxel (i, j, k) centred at
    origin + (i, j, k) * resolution_m), keeping ``radius_m`` clear, at the height of ``start`` or,
    where the map has no way there, at the goal's (the sub-goal then at the goal's height).

    Cells within ``escape_m`` of the vehicle are passable, so a vehicle inside a virtual obstacle
    can leave it. A goal outside the grid is reached through the grid's border on the goal's side:
    the route ends at the cell of that border minimising route length + straight distance to the
    goal. Returns None when the
    vehicle is outside the grid (no map to route on)."""
    hard = np.asarray(hard, dtype=np.float32)
    origin_a = np.asarray(origin, dtype=np.float64)
    start = np.asarray(start, dtype=np.float64)
    goal = np.asarray(goal, dtype=np.float64)
    index = np.rint((start - origin_a) / resolution_m).astype(int)
    if np.any(index < 0) or np.any(index >= hard.shape):
        return None
    band = max(1, math.ceil(radius_m / resolution_m))
    # The vehicle's own height first; where the known map has no way there, the goal's height
    # (a vehicle that climbed over a glossy floor met a doorway's lintel at 2.4 m and held
    # in front of it until the demo's timeout, while the doorway was open at the goal's 1.2 m).
    goal_k = int(np.clip(np.rint((goal[2] - origin_a[2]) / resolution_m), 0, hard.shape[2] - 1))

    def search(level: int):
        return _search_at(
            hard, level, band, origin_a, resolution_m, start, goal, radius_m, escape_m
        )

    level = int(index[2])
    end, reaches_goal, mcp, blocked = search(level)
    if not reaches_goal and abs(goal_k - level) > band:
        found = search(goal_k)
        if found[1]:
            level = goal_k
            end, reaches_goal, mcp, blocked = found
    nx, ny = blocked.shape
    path = np.asarray(mcp.traceback(tuple(int(v) for v in end)), dtype=np.float64)
    points = origin_a[:2] + path * resolution_m
    points[0] = start[:2]
    if reaches_goal:
        points = np.vstack([points, goal[:2]])
    steps = np.linalg.norm(np.diff(points, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(steps)])
    length = float(arc[-1])
    if height_first_subgoal:
        # The goal's height within max_subgoal_m of the vehicle's, the way along the route with
        # the distance that remains (see height_first).
        z = start[2] + float(np.clip(goal[2] - start[2], -max_subgoal_m, max_subgoal_m))
        target = min(math.sqrt(max(max_subgoal_m**2 - (z - start[2]) ** 2, 0.0)), length)
    else:
        # The goal's height reached in proportion to the way along the route.
        target = min(max_subgoal_m, length)
        share = target / length if length > 1e-9 else 1.0
        z = start[2] + share * (goal[2] - start[2]) if level == index[2] else goal[2]
    k = int(np.searchsorted(arc, target))
    if k == 0:
        xy = points[0]
    elif k >= len(points):
        xy = points[-1]
    else:
        w = (target - arc[k - 1]) / max(steps[k - 1], 1e-9)
        xy = points[k - 1] + w * (points[k] - points[k - 1])
    subgoal = np.array([xy[0], xy[1], z])
    straight = goal - start
    distance = float(np.linalg.norm(straight))
    if distance == 0:
        straight_sub = goal
    elif height_first_subgoal:
        straight_sub = start + height_first(straight, max_subgoal_m)
    else:
        straight_sub = start + straight * min(1.0, max_subgoal_m / distance)
    # A detour only where the straight way to the straight sub-goal is blocked and the route gets
    # around: in open space the grid's staircase and far virtual obstacles would only add wander.
    n = max(2, int(np.linalg.norm(straight_sub[:2] - start[:2]) / (0.5 * resolution_m)) + 1)
    line = np.linspace(start[:2], straight_sub[:2], n)
    cells = np.rint((line - origin_a[:2]) / resolution_m).astype(int)
    inside = np.all((cells >= 0) & (cells < np.array([nx, ny])), axis=1)
    straight_blocked = bool(blocked[cells[inside, 0], cells[inside, 1]].any())
    # Routed at the goal's height, the straight way at the vehicle's was blocked.
    detour = (straight_blocked or level != index[2]) and reaches_goal
    return Route(
        subgoal=subgoal if detour else straight_sub,
        length_m=length,
        reaches_goal=reaches_goal,
        detour=detour,
    )


def _search_at(
    hard: np.ndarray,
    level: int,
    band: int,
    origin: np.ndarray,
    resolution_m: float,
    start: np.ndarray,
    goal: np.ndarray,
    radius_m: float,
    escape_m: float,
) -> tuple[tuple[int, int], bool, MCP_Geometric, np.ndarray]:
    """The cheapest-route search in the height band around voxel layer ``level``: (the route's
    end cell, whether it reaches the goal, the search to trace it back, the blocked cells)."""
    # Blocked where any voxel of the height band is closer than the vehicle's radius.
    k0, k1 = max(0, level - band), min(hard.shape[2], level + band + 1)
    with np.errstate(invalid="ignore"):
        blocked = ~(np.nan_to_num(hard[:, :, k0:k1], nan=-1.0).min(axis=2) > radius_m)
    nx, ny = blocked.shape
    ii, jj = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    centres = origin[:2] + np.stack([ii, jj], axis=-1) * resolution_m
    blocked &= np.linalg.norm(centres - start[:2], axis=-1) > escape_m
    costs = np.where(blocked, np.inf, 1.0)
    mcp = MCP_Geometric(costs, fully_connected=True)
    index = np.rint((start[:2] - origin[:2]) / resolution_m).astype(int)
    cumulative, _ = mcp.find_costs([(int(index[0]), int(index[1]))])
    to_goal = np.linalg.norm(centres - goal[:2], axis=-1)
    reachable = np.isfinite(cumulative)
    goal_xy = np.rint((goal[:2] - origin[:2]) / resolution_m).astype(int)
    goal_outside = bool(np.any(goal_xy < 0) or goal_xy[0] >= nx or goal_xy[1] >= ny)
    # Exits: the border cells on the sides the goal lies beyond. From a cell on any other side
    # the straight rest to the goal would cross the grid again, through whatever blocked the way
    # inside it (a route out of the back of the grid led the vehicle away from a blocked doorway
    # and back, in loops).
    border = np.zeros_like(reachable)
    border[0, :] |= goal_xy[0] < 0
    border[-1, :] |= goal_xy[0] >= nx
    border[:, 0] |= goal_xy[1] < 0
    border[:, -1] |= goal_xy[1] >= ny
    if not goal_outside and reachable[goal_xy[0], goal_xy[1]]:
        return (int(goal_xy[0]), int(goal_xy[1])), True, mcp, blocked
    if goal_outside and (reachable & border).any():
        # Beyond the grid nothing is known: leave through the border cell with the shortest
        # route + straight rest (the slight extra weight breaks the ties of a free straight line).
        total = np.where(reachable & border, cumulative * resolution_m + to_goal * 1.001, np.inf)
        end = np.unravel_index(int(np.argmin(total)), total.shape)
        return (int(end[0]), int(end[1])), True, mcp, blocked
    # The known map has no way to the goal: go to the reachable cell nearest it and wait.
    nearest = np.where(reachable, to_goal, np.inf)
    end = np.unravel_index(int(np.argmin(nearest)), nearest.shape)
    return (int(end[0]), int(end[1])), False, mcp, blocked
