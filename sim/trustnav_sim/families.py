"""Procedural scene families for closed-loop evaluation, and the seed ranges reserved for it.

Each family is a deterministic function of an integer seed that builds one kind of hard room:
shelf aisles ending in a mirror or glass, glass offices, glass partitions with a way round, glare,
skylights, low ceilings, clutter with every hazard. Rooms are 12-22 m long and 6-14 m wide; every
passage the layout leaves is at least 1.2 m wide, so a vehicle of radius 0.2 m can fly through at
1.5 m. Scenes carry no start or goal: ``trustnav_sim.pairs`` samples those.

Seeds from VALIDATION_SEEDS are for choosing settings on closed-loop flights; HELDOUT_SEEDS are
the held-out test suite. Datasets refuse both (``reserved_seed_problem``), so nothing trains on
them."""

from __future__ import annotations

import logging
import math
import zlib
from collections.abc import Callable

import numpy as np

from trustnav_sim.materials import Material
from trustnav_sim.scene import Box, Light, Scene, _Builder, _shelf_unit, room_walls

logger = logging.getLogger(__name__)

FAMILIES: tuple[str, ...] = (
    "aisle_end",
    "glass_office",
    "side_partition",
    "glare_hall",
    "skylight",
    "low_ceiling",
    "mixed_clutter",
)

#: Seeds for choosing (tuning) settings on closed-loop flights.
VALIDATION_SEEDS: range = range(1_000_000_000, 1_000_100_000)
#: Seeds of the held-out closed-loop test suite.
HELDOUT_SEEDS: range = range(1_000_100_000, 1_000_200_000)

_RESERVED = (
    (VALIDATION_SEEDS, "validation", "trustnav eval flights --suite val"),
    (HELDOUT_SEEDS, "held-out evaluation", "trustnav eval flights --suite heldout"),
)

_PASSAGE_M = 1.2  # narrowest gap a layout leaves between obstacles (and between them and walls)


def reserved_seed_problem(seed: int) -> str | None:
    """None for an ordinary seed; for one in a reserved range, a sentence naming the range and
    its bounds (what training data generators print when they refuse it)."""
    for seeds, label, command in _RESERVED:
        if seed in seeds:
            return (
                f"seed {seed} lies in the {label} range {seeds.start}..{seeds.stop - 1} ({command})"
            )
    return None


def generate_family_scene(family: str, seed: int) -> Scene:
    """The scene of ``family`` for ``seed`` (>= 0): the same for the same pair, named
    ``f"{family}_{seed}"``. ValueError for an unknown family or a negative seed."""
    if family not in _GENERATORS:
        raise ValueError(f"unknown scene family {family!r}; known families: {', '.join(FAMILIES)}")
    if not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    # The family's name is part of the seed: the same number gives unrelated rooms per family
    # (and unrelated to generate_scene's warehouses).
    rng = np.random.default_rng([zlib.crc32(family.encode()), int(seed)])
    b = _Builder(rng)
    size = _GENERATORS[family](b)
    length, width, height = (round(v, 3) for v in size)
    boxes, lights = _flip(b, length, width)
    scene = Scene(
        name=f"{family}_{seed}",
        bounds=((0.0, 0.0, 0.0), (length, width, height)),
        boxes=boxes,
        lights=lights,
        ambient=round(float(rng.uniform(0.28, 0.36)), 3),
    )
    logger.debug("generated %s: %d boxes, %d lights", scene.name, len(boxes), len(lights))
    return scene


# --- shared pieces --------------------------------------------------------------------------------


def _flip(b: _Builder, length: float, width: float) -> tuple[list[Box], list[Light]]:
    """Mirror the layout in x and/or y at random, so that no family has a fixed orientation."""
    fx, fy = bool(b.rng.random() < 0.5), bool(b.rng.random() < 0.5)
    if not (fx or fy):
        return b.boxes, b.lights

    def point(p):
        x, y, z = p
        return (round(length - x, 3) if fx else x, round(width - y, 3) if fy else y, z)

    boxes = [
        Box(
            center=point(box.center),
            size=box.size,
            yaw=-box.yaw if fx != fy else box.yaw,
            material=box.material,
        )
        for box in b.boxes
    ]
    lights = [
        Light(position=point(light.position), intensity=light.intensity) for light in b.lights
    ]
    return boxes, lights


class _Placer:
    """Reserves free rectangles on the floor, so obstacles keep _PASSAGE_M between each other and
    from the walls (each rectangle is its object grown by half a passage)."""

    def __init__(self, b: _Builder, length: float, width: float) -> None:
        self.b, self.length, self.width = b, length, width
        self.taken: list[tuple[float, float, float, float]] = []

    def reserve(self, x0: float, y0: float, x1: float, y1: float) -> None:
        self.taken.append((x0, y0, x1, y1))

    def free(self, rect: tuple[float, float, float, float]) -> bool:
        x0, y0, x1, y1 = rect
        return all(x1 <= a0 or x0 >= a1 or y1 <= b0 or y0 >= b1 for a0, b0, a1, b1 in self.taken)

    def place(
        self,
        sx: float,
        sy: float,
        tries: int = 40,
        x_span: tuple[float, float] | None = None,
        y_span: tuple[float, float] | None = None,
    ) -> tuple[float, float] | None:
        """Centre of a free sx x sy footprint (axis-aligned extent), reserved; None if none found."""
        pad = _PASSAGE_M / 2
        xs = x_span or (0.0, self.length)
        ys = y_span or (0.0, self.width)
        lo_x, hi_x = xs[0] + 2 * pad + sx / 2, xs[1] - 2 * pad - sx / 2
        lo_y, hi_y = ys[0] + 2 * pad + sy / 2, ys[1] - 2 * pad - sy / 2
        if lo_x > hi_x or lo_y > hi_y:
            return None
        for _ in range(tries):
            cx, cy = self.b.uniform((lo_x, hi_x)), self.b.uniform((lo_y, hi_y))
            rect = (cx - sx / 2 - pad, cy - sy / 2 - pad, cx + sx / 2 + pad, cy + sy / 2 + pad)
            if self.free(rect):
                self.taken.append(rect)
                return cx, cy
        return None


def _extent(sx: float, sy: float, yaw: float) -> tuple[float, float]:
    """Axis-aligned xy extent of an sx x sy footprint turned by ``yaw``."""
    c, s = abs(math.cos(yaw)), abs(math.sin(yaw))
    return c * sx + s * sy, s * sx + c * sy


def _lamp_grid(
    b: _Builder,
    x_span: tuple[float, float],
    y_span: tuple[float, float],
    z: float,
    spacing: float,
    intensity: float,
) -> None:
    """Point lights on a grid about ``spacing`` apart over the rectangle, at height z."""
    nx = max(1, round((x_span[1] - x_span[0]) / spacing))
    ny = max(1, round((y_span[1] - y_span[0]) / spacing))
    for i in range(nx):
        for j in range(ny):
            x = x_span[0] + (i + 0.5) * (x_span[1] - x_span[0]) / nx
            y = y_span[0] + (j + 0.5) * (y_span[1] - y_span[0]) / ny
            b.light((x, y, z), intensity)


def _pane_line(
    b: _Builder,
    along_x: bool,
    fixed: float,
    a: float,
    c: float,
    height: float,
    z0: float = 0.0,
    pane_w: tuple[float, float] = (1.0, 1.6),
    post: float = 0.05,
) -> None:
    """Glass panes between thin diffuse posts on the line from a to c (along x at y = fixed, or
    along y at x = fixed), from z0 up ``height``."""
    panes = max(1, round((c - a) / b.uniform(pane_w)))
    width = (c - a) / panes
    zc = z0 + height / 2
    for i in range(panes):
        t = a + (i + 0.5) * width
        centre = (t, fixed, zc) if along_x else (fixed, t, zc)
        size = (width - post, 0.02, height) if along_x else (0.02, width - post, height)
        b.box(centre, size, Material.GLASS)
    for i in range(panes + 1):
        t = a + i * width
        centre = (t, fixed, zc) if along_x else (fixed, t, zc)
        b.box(centre, (post, post, height), Material.DIFFUSE)


def _pallet(b: _Builder, cx: float, cy: float, yaw: float) -> None:
    """A pallet (1.2 x 0.8 m), usually with cargo on it."""
    b.box((cx, cy, 0.075), (1.2, 0.8, 0.15), Material.DIFFUSE, yaw=yaw)
    if b.rng.random() < 0.8:
        h = b.uniform((0.4, 1.5))
        size = (b.uniform((0.8, 1.15)), b.uniform((0.6, 0.78)), h)
        b.box((cx, cy, 0.15 + h / 2), size, Material.DIFFUSE, yaw=yaw)


def _place_pallets(b: _Builder, placer: _Placer, n: int, **spans) -> None:
    for _ in range(n):
        yaw = float(b.rng.choice([0.0, math.pi / 2])) + b.uniform((-0.2, 0.2))
        ex, ey = _extent(1.2, 0.8, yaw)
        spot = placer.place(ex, ey, **spans)
        if spot is not None:
            _pallet(b, spot[0], spot[1], yaw)


def _place_crates(b: _Builder, placer: _Placer, n: int) -> None:
    """Stacks of one to three crates."""
    for _ in range(n):
        sx, sy = b.uniform((0.6, 1.2)), b.uniform((0.6, 1.2))
        yaw = b.uniform((-0.5, 0.5))
        spot = placer.place(*_extent(sx, sy, yaw))
        if spot is None:
            continue
        z = 0.0
        for _ in range(int(b.rng.integers(1, 4))):
            h = b.uniform((0.4, 0.8))
            b.box((spot[0], spot[1], z + h / 2), (sx, sy, h), Material.DIFFUSE, yaw=yaw)
            z += h
            sx, sy = sx * b.uniform((0.75, 1.0)), sy * b.uniform((0.75, 1.0))


def _place_pillars(b: _Builder, placer: _Placer, n: int, height: float) -> None:
    for _ in range(n):
        w = b.uniform((0.3, 0.6))
        spot = placer.place(w, w)
        if spot is not None:
            b.box((spot[0], spot[1], height / 2), (w, w, height), Material.DIFFUSE)


def _glossy_zone(
    b: _Builder,
    length: float,
    width: float,
    size: tuple[float, float],
    at: tuple[float, float] | None = None,
) -> None:
    """A glossy floor patch (polished concrete, a spill) 1 cm thick, inside the room."""
    sx, sy = min(size[0], length - 0.4), min(size[1], width - 0.4)
    if at is None:
        at = (
            b.uniform((sx / 2 + 0.2, length - sx / 2 - 0.2)),
            b.uniform((sy / 2 + 0.2, width - sy / 2 - 0.2)),
        )
    cx = float(np.clip(at[0], sx / 2 + 0.2, length - sx / 2 - 0.2))
    cy = float(np.clip(at[1], sy / 2 + 0.2, width - sy / 2 - 0.2))
    b.box((cx, cy, 0.005), (sx, sy, 0.01), Material.GLOSSY)


def _wall_mirror(b: _Builder, length: float, width: float, height: float, wall: int) -> None:
    """A mirror panel on a room wall (0 south, 1 east, 2 north, 3 west), facing in."""
    w, h = b.uniform((1.0, 2.4)), b.uniform((1.5, min(2.4, height - 0.5)))
    z = 0.3 + h / 2
    if wall in (0, 2):
        x = b.uniform((w / 2 + 0.5, length - w / 2 - 0.5))
        b.box((x, 0.015 if wall == 0 else width - 0.015, z), (w, 0.02, h), Material.MIRROR)
    else:
        y = b.uniform((w / 2 + 0.5, width - w / 2 - 0.5))
        b.box((length - 0.015 if wall == 1 else 0.015, y, z), (0.02, w, h), Material.MIRROR)


def _wall_window(b: _Builder, length: float, width: float, height: float, wall: int) -> None:
    """A bright window (emitter) on a room wall, above head height of the flight."""
    w, h = b.uniform((1.2, 3.0)), b.uniform((0.8, 1.4))
    z = b.uniform((min(1.8, height - h / 2 - 0.3), height - h / 2 - 0.3))
    if wall in (0, 2):
        x = b.uniform((w / 2 + 0.3, length - w / 2 - 0.3))
        b.box((x, 0.025 if wall == 0 else width - 0.025, z), (w, 0.05, h), Material.EMITTER)
    else:
        y = b.uniform((w / 2 + 0.3, width - w / 2 - 0.3))
        b.box((length - 0.025 if wall == 1 else 0.025, y, z), (0.05, w, h), Material.EMITTER)


def _skylights(
    b: _Builder, length: float, width: float, height: float, n: int, power: tuple[float, float]
) -> list[tuple[float, float, float, float]]:
    """Up to ``n`` non-overlapping skylights (emitters in the ceiling), each with a bright point
    light below it (the sun through it). Returns their rectangles (x0, y0, x1, y1)."""
    rects: list[tuple[float, float, float, float]] = []
    for _ in range(n * 10):
        if len(rects) == n:
            break
        sx, sy = b.uniform((1.2, 3.0)), b.uniform((1.2, 3.0))
        cx = b.uniform((sx / 2 + 1.0, length - sx / 2 - 1.0))
        cy = b.uniform((sy / 2 + 1.0, width - sy / 2 - 1.0))
        rect = (cx - sx / 2 - 0.5, cy - sy / 2 - 0.5, cx + sx / 2 + 0.5, cy + sy / 2 + 0.5)
        if any(
            not (r[2] <= rect[0] or rect[2] <= r[0] or r[3] <= rect[1] or rect[3] <= r[1])
            for r in rects
        ):
            continue
        rects.append(rect)
        b.box((cx, cy, height - 0.025), (sx, sy, 0.05), Material.EMITTER)
        b.light((cx, cy, height - 0.4), b.uniform(power))
    return [(r[0] + 0.5, r[1] + 0.5, r[2] - 0.5, r[3] - 0.5) for r in rects]


def _standing_glass(
    b: _Builder, cx: float, cy: float, w: float, h: float, yaw: float, material: Material
) -> None:
    """A free-standing pane (glass screen or mirror) on two low feet, turned by ``yaw``."""
    b.box((cx, cy, 0.05 + h / 2), (w, 0.02, h), material, yaw=yaw)
    c, s = math.cos(yaw), math.sin(yaw)
    for t in (-w / 2 + 0.15, w / 2 - 0.15):
        b.box((cx + c * t, cy + s * t, 0.025), (0.08, 0.4, 0.05), Material.DIFFUSE, yaw=yaw)


# --- the families -------------------------------------------------------------------------------


def _aisle_end(b: _Builder) -> tuple[float, float, float]:
    """Pallet-rack aisles along x that end in a mirror (on a backing wall) or a glass wall; a
    walkway beside the racks and often a cross aisle just before the end lead round to the open
    floor beyond. Sometimes a glass door stands open half across an aisle."""
    length, height = b.uniform((14.0, 22.0)), b.uniform((4.5, 6.0))
    aisle, depth = b.uniform((2.4, 3.2)), 1.0
    n_aisles = 1 if b.rng.random() < 0.5 else 2
    walkway = b.uniform((1.8, 3.0))
    width = 0.1 + depth + n_aisles * (aisle + depth) + walkway
    if width < 7.0:
        walkway += 7.0 - width
        width = 7.0
    rack_h = b.uniform((3.0, min(4.2, height - 0.8)))
    x0 = b.uniform((1.5, 2.5))
    x_end = b.uniform((0.55, 0.72)) * length
    # A cross aisle through the racks shortly before the aisles' end (not through the rack
    # against the wall, which would lead nowhere).
    cross = None
    if b.rng.random() < 0.6:
        gap = b.uniform((1.6, 2.2))
        g1 = x_end - b.uniform((0.4, 2.0))
        cross = (g1 - gap, g1)
    fill = b.uniform((0.4, 0.8))
    rows = [0.1 + depth / 2 + r * (aisle + depth) for r in range(n_aisles + 1)]
    for r, y in enumerate(rows):
        spans = [(x0, x_end)]
        if cross is not None and r > 0:
            spans = [(x0, cross[0]), (cross[1], x_end)]
        for a, c in spans:
            if c - a < 1.0:
                continue
            units = max(1, round((c - a) / b.uniform((2.2, 3.0))))
            unit = (c - a) / units
            for k in range(units):
                _shelf_unit(b, a + k * unit, a + (k + 1) * unit, y, depth, rack_h, fill)
    for r in range(n_aisles):
        y_lo, y_hi = rows[r] + depth / 2, rows[r + 1] - depth / 2  # rack faces
        yc = (y_lo + y_hi) / 2
        if b.rng.random() < 0.5:
            # A mirror across the aisle's end, on a diffuse backing wall.
            b.box((x_end + 0.04, yc, rack_h / 2), (0.08, aisle, rack_h), Material.DIFFUSE)
            h_m = b.uniform((2.4, rack_h - 0.1))
            b.box((x_end - 0.011, yc, 0.1 + h_m / 2), (0.02, aisle - 0.04, h_m), Material.MIRROR)
        else:
            _pane_line(b, False, x_end, y_lo, y_hi, rack_h, pane_w=(0.9, 1.5))
        if b.rng.random() < 0.4:
            # A glass door swung open into the aisle, hinged at one rack face.
            w = min(b.uniform((0.9, 1.1)), aisle - _PASSAGE_M - 0.1)
            x = b.uniform((x0 + 2.0, x_end - 2.5))
            if cross is not None and cross[0] - 1.0 < x < cross[1] + 1.0:
                x = max(cross[0] - 1.5, x0 + 1.0)
            south = bool(b.rng.random() < 0.5)
            y = y_lo + w / 2 if south else y_hi - w / 2
            b.box((x, y, 0.02 + 1.05), (0.02, w, 2.1), Material.GLASS)
            b.box(
                (x, y_lo + 0.03 if south else y_hi - 0.03, 1.1), (0.05, 0.05, 2.2), Material.DIFFUSE
            )
    # The open floor beyond the end: a few pallets, a glossy patch now and then.
    placer = _Placer(b, length, width)
    placer.reserve(0.0, 0.0, x_end + 0.1, rows[-1] + depth / 2 + _PASSAGE_M / 2)
    _place_pallets(b, placer, int(b.rng.integers(0, 4)), x_span=(x_end + 0.1, length))
    if b.rng.random() < 0.4:
        _glossy_zone(b, length, width, (b.uniform((2.0, 5.0)), b.uniform((1.5, 3.0))))
    # Lamps over each aisle, over the walkway and over the open floor.
    lamp_ys = [(rows[r] + rows[r + 1]) / 2 for r in range(n_aisles)]
    lamp_ys.append(rows[-1] + depth / 2 + walkway / 2)
    nx = max(2, round(length / 4.0))
    for i in range(nx):
        x = (i + 0.5) * length / nx
        for y in lamp_ys:
            b.light((x, y, height - 0.3), b.uniform((5.0, 7.0)))
    return length, width, height


def _glass_office(b: _Builder) -> tuple[float, float, float]:
    """One or two offices walled in glass panes, with a roof or open to the hall, on the hall
    floor; each has a doorway (open, or a closed glass door under a transom) and desks inside.
    Open-plan desks stand in the hall."""
    length, width, height = b.uniform((12.0, 22.0)), b.uniform((8.0, 14.0)), b.uniform((4.0, 6.0))
    placer = _Placer(b, length, width)
    n = 2 if length > 15.0 and b.rng.random() < 0.5 else 1
    for _ in range(n):
        sx = b.uniform((3.5, 6.0))
        sy = b.uniform((3.0, min(5.0, width - 3.2)))
        spot = placer.place(sx + 0.4, sy + 0.4)  # room to open a door outwards and still pass
        if spot is None:
            continue
        _office(b, spot[0], spot[1], sx, sy, height)
    for _ in range(int(b.rng.integers(2, 6))):
        w, d = b.uniform((1.2, 1.8)), b.uniform((0.7, 0.9))
        yaw = float(b.rng.choice([0.0, math.pi / 2]))
        spot = placer.place(*_extent(w, d, yaw))
        if spot is not None:
            b.box((spot[0], spot[1], 0.375), (w, d, 0.75), Material.DIFFUSE, yaw=yaw)
    if b.rng.random() < 0.4:
        _glossy_zone(b, length, width, (b.uniform((2.0, 6.0)), b.uniform((1.5, 4.0))))
    _lamp_grid(b, (0.0, length), (0.0, width), height - 0.3, 4.5, b.uniform((6.0, 8.0)))
    return length, width, height


def _office(b: _Builder, cx: float, cy: float, sx: float, sy: float, hall_h: float) -> None:
    pane_h = b.uniform((2.6, 3.0))
    roof = bool(b.rng.random() < 0.6)
    door_open = bool(b.rng.random() < 0.6)
    door_wall = int(b.rng.integers(0, 4))
    for k, (along_x, fixed, lo, span) in enumerate(room_walls(cx, cy, sx, sy)):
        if k != door_wall:
            _pane_line(b, along_x, fixed, lo, lo + span, pane_h)
            continue
        door_w = b.uniform((1.3, 1.6)) if door_open else 1.0
        at = lo + b.uniform((0.5 + door_w / 2, span - 0.5 - door_w / 2))
        _pane_line(b, along_x, fixed, lo, at - door_w / 2, pane_h)
        _pane_line(b, along_x, fixed, at + door_w / 2, lo + span, pane_h)
        door = (at, fixed) if along_x else (fixed, at)
        thin = (door_w, 0.1) if along_x else (0.1, door_w)
        b.box((*door, (2.2 + pane_h) / 2), (*thin, pane_h - 2.2), Material.DIFFUSE)  # transom
        if not door_open:
            leaf = (door_w - 0.04, 0.02) if along_x else (0.02, door_w - 0.04)
            b.box((*door, 1.1), (*leaf, 2.2), Material.GLASS)
    if roof:
        b.box((cx, cy, pane_h + 0.05), (sx + 0.05, sy + 0.05, 0.1), Material.DIFFUSE)
        b.light((cx, cy, pane_h - 0.25), b.uniform((2.5, 3.5)))
    # Desks against the south or north wall (not the door's), each with a chair.
    side = {0: 1, 2: -1}.get(door_wall, -1 if b.rng.random() < 0.5 else 1)
    for _ in range(int(b.rng.integers(1, 3))):
        w, d = min(b.uniform((1.2, 1.8)), sx - 1.6), b.uniform((0.7, 0.8))
        dx = b.uniform((-0.5, 0.5)) * (sx - w - 0.4)
        dy = side * (sy / 2 - d / 2 - 0.1)
        b.box((cx + dx, cy + dy, 0.375), (w, d, 0.75), Material.DIFFUSE)
        b.box((cx + dx, cy + dy - side * (d / 2 + 0.35), 0.45), (0.5, 0.5, 0.9), Material.DIFFUSE)


def _side_partition(b: _Builder) -> tuple[float, float, float]:
    """Glass partitions across a corridor or hall, each with an opening at one side (the way
    round); a few pallets along the walls, sometimes a wall mirror or a glossy patch."""
    length, width, height = b.uniform((14.0, 22.0)), b.uniform((6.0, 12.0)), b.uniform((4.0, 6.0))
    n = min(int(b.rng.integers(1, 4)), max(1, int((length - 6.0) // 3.0)))
    spacing = (length - 6.0) / n
    placer = _Placer(b, length, width)
    side = bool(b.rng.random() < 0.5)
    for k in range(n):
        x = 3.0 + (k + b.uniform((0.3, 0.7))) * spacing
        gap = b.uniform((1.4, 2.2))
        if b.rng.random() < 0.6:
            side = not side  # mostly a slalom: the opening alternates sides
        full = b.rng.random() < 0.6
        pane_h = height - 0.01 if full else b.uniform((3.2, height - 0.3))
        a, c = (gap, width) if side else (0.0, width - gap)
        _pane_line(b, False, x, a, c, pane_h)
        placer.reserve(x - 1.5, 0.0, x + 1.5, width)
    _place_pallets(b, placer, int(b.rng.integers(1, 5)))
    if b.rng.random() < 0.4:
        _wall_mirror(b, length, width, height, int(b.rng.choice([0, 2])))
    if b.rng.random() < 0.4:
        _glossy_zone(b, length, width, (b.uniform((2.0, 6.0)), b.uniform((1.5, 3.5))))
    _lamp_grid(b, (0.0, length), (0.0, width), height - 0.3, 4.5, b.uniform((6.0, 8.0)))
    return length, width, height


def _glare_hall(b: _Builder) -> tuple[float, float, float]:
    """A hall whose east wall is a bank of lamp panels (emitters, lit bright), glossy floor zones
    (one in front of the panels), an angled free-standing glass screen, a few pillars and pallets."""
    length, width, height = b.uniform((14.0, 22.0)), b.uniform((8.0, 14.0)), b.uniform((4.5, 6.0))
    cols, rows = int(b.rng.integers(2, 5)), int(b.rng.integers(1, 3))
    pw, ph = b.uniform((1.2, 2.0)), b.uniform((0.6, 1.1))
    z_lo = b.uniform((1.0, 1.6))
    for i in range(cols):
        y = (i + 0.5) * width / cols
        for j in range(rows):
            z = min(z_lo + j * (ph + 0.3) + ph / 2, height - ph / 2 - 0.2)
            b.box((length - 0.025, y, z), (0.05, min(pw, width / cols - 0.2), ph), Material.EMITTER)
        b.light((length - 1.2, y, z_lo + ph), b.uniform((6.0, 12.0)))
    depth = b.uniform((3.0, 6.0))
    _glossy_zone(
        b,
        length,
        width,
        (depth, b.uniform((0.5, 0.9)) * width),
        at=(length - depth / 2 - 0.3, width / 2),
    )
    for _ in range(int(b.rng.integers(1, 3))):
        _glossy_zone(b, length, width, (b.uniform((2.0, 6.0)), b.uniform((1.5, 4.0))))
    placer = _Placer(b, length, width)
    w, h = b.uniform((2.0, 3.5)), b.uniform((2.2, 2.8))
    yaw = (1 if b.rng.random() < 0.5 else -1) * b.uniform((0.3, 0.9)) + float(
        b.rng.choice([0.0, math.pi / 2])
    )
    spot = placer.place(*_extent(w, 0.4, yaw), x_span=(2.0, length - 2.0))
    if spot is not None:
        _standing_glass(b, spot[0], spot[1], w, h, yaw, Material.GLASS)
    _place_pillars(b, placer, int(b.rng.integers(0, 4)), height)
    _place_pallets(b, placer, int(b.rng.integers(1, 4)))
    _lamp_grid(b, (0.0, length), (0.0, width), height - 0.3, 5.0, b.uniform((5.0, 7.0)))
    return length, width, height


def _skylight(b: _Builder) -> tuple[float, float, float]:
    """A hall lit by skylights (ceiling emitters with sun-bright lights below), glossy patches
    (some right under a skylight, where its reflection lies), a few pallets and pillars."""
    length, width, height = b.uniform((12.0, 22.0)), b.uniform((8.0, 14.0)), b.uniform((4.5, 6.0))
    rects = _skylights(b, length, width, height, int(b.rng.integers(2, 6)), (15.0, 30.0))
    for x0, y0, x1, y1 in rects:
        if b.rng.random() < 0.6:
            size = (x1 - x0 + b.uniform((0.0, 2.0)), y1 - y0 + b.uniform((0.0, 2.0)))
            _glossy_zone(b, length, width, size, at=((x0 + x1) / 2, (y0 + y1) / 2))
    for _ in range(int(b.rng.integers(1, 3))):
        _glossy_zone(b, length, width, (b.uniform((1.5, 4.0)), b.uniform((1.0, 3.0))))
    placer = _Placer(b, length, width)
    _place_pillars(b, placer, int(b.rng.integers(1, 5)), height)
    _place_pallets(b, placer, int(b.rng.integers(2, 6)))
    _lamp_grid(b, (0.0, length), (0.0, width), height - 0.3, 6.0, b.uniform((3.0, 5.0)))
    return length, width, height


def _low_ceiling(b: _Builder) -> tuple[float, float, float]:
    """A corridor along the south wall, ceiling 2.4-3.0 m, with rooms off it behind a wall with
    doorways (and glazed sections or a closed glass door); a mirror on a wall, often a glossy
    corridor floor."""
    length, width, height = b.uniform((12.0, 22.0)), b.uniform((6.0, 12.0)), b.uniform((2.4, 3.0))
    corridor = b.uniform((2.0, min(3.0, width - 3.2)))
    wall_t = 0.12
    yw = corridor + wall_t / 2  # centre line of the corridor wall
    n_rooms = max(1, min(int(b.rng.integers(2, 4)), int(length // 4.5)))
    cuts = np.sort(b.rng.uniform(0.0, 1.0, n_rooms - 1)) if n_rooms > 1 else np.zeros(0)
    # Room borders along x: each room at least 4.5 m long.
    span = length - 4.5 * n_rooms
    borders = sorted([0.0, *(4.5 * (k + 1) + float(c) * span for k, c in enumerate(cuts)), length])
    openings: list[tuple[float, float, str]] = []  # (x from, x to, kind) in the corridor wall
    glass = False
    for r in range(n_rooms):
        a, c = borders[r], borders[r + 1]
        # Glass in the wall of most rooms, and always in at least one.
        want_glass = b.rng.random() < 0.7 or (r == n_rooms - 1 and not glass)
        w = b.uniform((1.2, 1.6))
        at = b.uniform((a + 0.4 + w / 2, c - 0.4 - w / 2))
        free = [(a + 0.3, at - w / 2 - 0.3), (at + w / 2 + 0.3, c - 0.3)]
        if want_glass and max(f[1] - f[0] for f in free) <= 1.3:
            # Too little wall either side: the doorway moves to the room's west end.
            at = a + 0.4 + w / 2
            free = [(at + w / 2 + 0.3, c - 0.3)]
        openings.append((at - w / 2, at + w / 2, "door"))
        free = [f for f in free if f[1] - f[0] > 1.3]
        if want_glass and free:
            glass = True
            f = free[int(b.rng.integers(0, len(free)))]
            glass_w = min(b.uniform((1.2, 3.0)), f[1] - f[0])
            g0 = b.uniform((f[0], max(f[0], f[1] - glass_w)))
            kind = "glass_door" if glass_w < 1.6 and b.rng.random() < 0.5 else "glazing"
            openings.append((g0, g0 + (1.0 if kind == "glass_door" else glass_w), kind))
        if r > 0 and b.rng.random() < 0.5:
            # A doorway between this room and the previous one, in the cross wall.
            dw = b.uniform((1.2, 1.5))
            y_at = b.uniform((yw + wall_t / 2 + 0.3 + dw / 2, width - 0.3 - dw / 2))
            _wall_y(b, a, yw + wall_t / 2, width, height, wall_t, [(y_at - dw / 2, y_at + dw / 2)])
        elif r > 0:
            _wall_y(b, a, yw + wall_t / 2, width, height, wall_t, [])
    openings.sort()
    x = 0.0
    door_h = min(2.1, height - 0.1)
    for o0, o1, kind in openings:
        if o0 - x > 0.01:
            b.box(((x + o0) / 2, yw, height / 2), (o0 - x, wall_t, height), Material.DIFFUSE)
        lintel_z = door_h if kind != "glazing" else height - 0.01
        if height - lintel_z > 0.01:
            b.box(
                ((o0 + o1) / 2, yw, (lintel_z + height) / 2),
                (o1 - o0, wall_t, height - lintel_z),
                Material.DIFFUSE,
            )
        if kind == "glazing":
            _pane_line(b, True, yw, o0, o1, height - 0.01, pane_w=(0.9, 1.4))
        elif kind == "glass_door":
            b.box(
                ((o0 + o1) / 2, yw, door_h / 2 + 0.005),
                (o1 - o0 - 0.04, 0.02, door_h),
                Material.GLASS,
            )
        x = o1
    if length - x > 0.01:
        b.box(((x + length) / 2, yw, height / 2), (length - x, wall_t, height), Material.DIFFUSE)
    # A mirror on the corridor's outer wall, sometimes another in a room; a glossy corridor floor.
    _wall_mirror(b, length, width, height, 0)
    if b.rng.random() < 0.4:
        _wall_mirror(b, length, width, height, 2)
    if b.rng.random() < 0.6:
        _glossy_zone(
            b,
            length,
            width,
            (b.uniform((4.0, length - 1.0)), corridor - 0.4),
            at=(length / 2, corridor / 2),
        )
    # Furniture in the rooms, against their north wall.
    for r in range(n_rooms):
        a, c = borders[r], borders[r + 1]
        if b.rng.random() < 0.7 and c - a > 2.5:
            w, d = min(b.uniform((1.2, 2.0)), c - a - 1.5), b.uniform((0.6, 0.9))
            b.box(
                ((a + c) / 2 + b.uniform((-0.3, 0.3)), width - d / 2 - 0.05, 0.4),
                (w, d, 0.8),
                Material.DIFFUSE,
            )
        b.light(((a + c) / 2, (yw + width) / 2, height - 0.15), b.uniform((2.5, 3.5)))
    n_corridor = max(2, round(length / 4.0))
    for i in range(n_corridor):
        b.light(
            ((i + 0.5) * length / n_corridor, corridor / 2, height - 0.15), b.uniform((2.5, 3.5))
        )
    return length, width, height


def _wall_y(
    b: _Builder,
    x: float,
    y0: float,
    y1: float,
    height: float,
    thickness: float,
    gaps: list[tuple[float, float]],
) -> None:
    """A full-height diffuse wall along y at x from y0 to y1, with doorways ``gaps`` (lintels
    above 2.1 m)."""
    door_h = min(2.1, height - 0.1)
    y = y0
    for g0, g1 in [*sorted(gaps), (y1, y1)]:
        if g0 - y > 0.01:
            b.box((x, (y + g0) / 2, height / 2), (thickness, g0 - y, height), Material.DIFFUSE)
        if g1 > g0:
            b.box(
                (x, (g0 + g1) / 2, (door_h + height) / 2),
                (thickness, g1 - g0, height - door_h),
                Material.DIFFUSE,
            )
        y = g1


def _mixed_clutter(b: _Builder) -> tuple[float, float, float]:
    """A hall with pallets, crate stacks and pillars, plus at least one hazard of every kind:
    glass (a short partition or a free-standing pane), a mirror, a glossy zone, an emitter."""
    length, width, height = b.uniform((14.0, 22.0)), b.uniform((8.0, 14.0)), b.uniform((4.0, 6.0))
    placer = _Placer(b, length, width)
    for _ in range(int(b.rng.integers(1, 3))):
        panes = int(b.rng.integers(1, 4))
        w = panes * b.uniform((1.0, 1.5))
        along_x = bool(b.rng.random() < 0.5)
        pane_h = b.uniform((2.0, min(3.0, height - 0.5)))
        spot = placer.place(w, 0.1) if along_x else placer.place(0.1, w)
        if spot is not None:
            fixed, mid = (spot[1], spot[0]) if along_x else (spot[0], spot[1])
            _pane_line(b, along_x, fixed, mid - w / 2, mid + w / 2, pane_h)
    if b.rng.random() < 0.5:
        w, h = b.uniform((1.5, 3.0)), b.uniform((2.0, 2.6))
        yaw = b.uniform((-math.pi / 2, math.pi / 2))
        spot = placer.place(*_extent(w, 0.4, yaw))
        if spot is not None:
            _standing_glass(b, spot[0], spot[1], w, h, yaw, Material.GLASS)
    _wall_mirror(b, length, width, height, int(b.rng.integers(0, 4)))
    if b.rng.random() < 0.6:
        w, h = b.uniform((1.0, 2.0)), b.uniform((1.5, 2.2))
        yaw = b.uniform((-math.pi / 2, math.pi / 2))
        spot = placer.place(*_extent(w, 0.4, yaw))
        if spot is not None:
            _standing_glass(b, spot[0], spot[1], w, h, yaw, Material.MIRROR)
    for _ in range(int(b.rng.integers(1, 4))):
        _glossy_zone(b, length, width, (b.uniform((1.5, 5.0)), b.uniform((1.0, 4.0))))
    _wall_window(b, length, width, height, int(b.rng.integers(0, 4)))
    if b.rng.random() < 0.5:
        _skylights(b, length, width, height, int(b.rng.integers(1, 3)), (10.0, 20.0))
    _place_pillars(b, placer, int(b.rng.integers(1, 5)), height)
    _place_pallets(b, placer, int(b.rng.integers(3, 8)))
    _place_crates(b, placer, int(b.rng.integers(2, 6)))
    _lamp_grid(b, (0.0, length), (0.0, width), height - 0.3, 5.0, b.uniform((5.0, 7.0)))
    return length, width, height


_GENERATORS: dict[str, Callable[[_Builder], tuple[float, float, float]]] = {
    "aisle_end": _aisle_end,
    "glass_office": _glass_office,
    "side_partition": _side_partition,
    "glare_hall": _glare_hall,
    "skylight": _skylight,
    "low_ceiling": _low_ceiling,
    "mixed_clutter": _mixed_clutter,
}
assert tuple(_GENERATORS) == FAMILIES
