"""The demo's world: a warehouse hall whose straight line from start to goal crosses hazards.

A freestanding glass partition blocks the direct line (stereo depth looks straight through it),
a mirror panel beside the route shows a corridor that is not there, a glossy floor strip beside
the route and a skylight add reflections and glare, and pallets and shelves are the ordinary obstacles. Every
hazard leaves a way around within the planner's horizon, so a careful planner reaches the goal.
"""

import numpy as np

from trustnav_sim.scene import Box, Light, Scene

FLIGHT_ALTITUDE_M = 1.5


def demo_scene(seed: int = 0) -> Scene:
    """A deterministic demo hall for ``seed`` (jitters hazard positions by a few decimetres)."""
    rng = np.random.default_rng(seed)
    length, width, height = 16.0, 9.0, 4.0
    mid = width / 2
    boxes: list[Box] = []

    def box(center, size, material="diffuse", yaw=0.0) -> None:
        boxes.append(
            Box(
                center=tuple(float(c) for c in center),
                size=tuple(float(s) for s in size),
                yaw=float(yaw),
                material=material,
            )
        )

    # Shelf rows along both long walls, with boxes on them (texture for stereo, real obstacles).
    for y in (0.55, width - 0.55):
        for x in np.arange(1.5, length - 1.0, 2.6):
            box((x, y, 1.2), (2.4, 0.9, 2.4))
    # Pallets and a crate on the floor near the route.
    box((3.4, mid + 1.9, 0.35), (1.2, 1.0, 0.7))
    box((8.0 + rng.uniform(-0.3, 0.3), mid - 2.3, 0.5), (1.0, 1.0, 1.0))
    box((12.5, mid + 2.2, 0.6), (1.2, 1.2, 1.2))
    # The glass partition across the direct line, passable on its south side.
    glass_x = 6.0 + rng.uniform(-0.3, 0.3)
    box((glass_x, mid + 0.7, 1.4), (0.03, 2.6, 2.8), material="glass")
    box((glass_x, mid + 0.7, 2.85), (0.08, 2.6, 0.1))  # its top rail, as real partitions have
    # A mirror panel beside the route, angled so it shows a false corridor.
    box(
        (10.2, mid + 1.6 + rng.uniform(-0.2, 0.2), 1.3),
        (0.04, 1.8, 2.2),
        material="mirror",
        yaw=0.35,
    )
    # A glossy floor strip beside the route (its reflections of the lamps read as unreliable) and a
    # skylight (emitter) over the last stretch.
    box((8.5, mid + 2.5, 0.005), (4.0, 1.2, 0.01), material="glossy")
    box((13.5, mid - 0.5, height - 0.05), (1.6, 1.2, 0.05), material="emitter")
    lights = [Light(position=(x, mid, height - 0.3), intensity=9.0) for x in (2.5, 6.5, 10.5, 14.5)]
    start = (1.6, mid - 0.2 + rng.uniform(-0.2, 0.2), FLIGHT_ALTITUDE_M)
    goal = (length - 1.6, mid + rng.uniform(-0.3, 0.3), FLIGHT_ALTITUDE_M)
    return Scene(
        name=f"demo_hall_{seed}",
        bounds=((0.0, 0.0, 0.0), (length, width, height)),
        boxes=boxes,
        lights=lights,
        start=start,
        goal=goal,
    )
