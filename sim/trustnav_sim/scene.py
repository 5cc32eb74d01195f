"""Warehouse scenes: the JSON file format a person can write by hand, and a seeded generator.

A scene is boxes (each with a material) inside an axis-aligned room whose floor, ceiling and walls
are solid, plus point lights. World frame ENU, z up, metres, yaw in radians about +z."""

import json
import logging
import math
from pathlib import Path
from typing import Annotated

import numpy as np
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationError, model_validator

from trustnav_sim.materials import Material

logger = logging.getLogger(__name__)


class SceneError(ValueError):
    """A scene file or scene value is malformed; the message names the file and the field."""


def _finite3(v: tuple[float, float, float]) -> tuple[float, float, float]:
    if not all(math.isfinite(x) for x in v):
        raise ValueError(f"must be three finite numbers, got {list(v)}")
    return v


Vec3 = Annotated[tuple[float, float, float], AfterValidator(_finite3)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Box(_Strict):
    """An oriented box: centre [m], full edge lengths [m] along its own x, y, z, yaw about +z [rad]."""

    center: Vec3
    size: Vec3
    yaw: float = 0.0
    material: Material

    @model_validator(mode="after")
    def _check(self) -> "Box":
        if min(self.size) <= 0.0:
            raise ValueError(f"size must be positive along every axis, got {list(self.size)}")
        if not math.isfinite(self.yaw):
            raise ValueError(f"yaw must be finite, got {self.yaw}")
        if self.material is Material.NONE:
            raise ValueError("material 'none' is for pixels that hit nothing, not for a box")
        return self


class Light(_Strict):
    """A point light. ``intensity`` I lights an albedo-1 surface facing it at d metres to I/d^2
    (1.0 is white at the default exposure)."""

    position: Vec3
    intensity: float = Field(ge=0.0, allow_inf_nan=False)


class Scene(_Strict):
    """A warehouse: room ``bounds`` [[xmin,ymin,zmin],[xmax,ymax,zmax]] (its six faces are solid),
    ``boxes``, ``lights``, an ``ambient`` light level, and optional ``start`` / ``goal`` points."""

    name: str = Field(min_length=1)
    bounds: tuple[Vec3, Vec3]
    boxes: list[Box]
    lights: list[Light]
    ambient: float = Field(default=0.3, ge=0.0, le=2.0)
    start: Vec3 | None = None
    goal: Vec3 | None = None

    @model_validator(mode="after")
    def _check(self) -> "Scene":
        lo, hi = self.bounds
        if not all(a < b for a, b in zip(lo, hi, strict=True)):
            raise ValueError(
                f"bounds must have min < max on every axis, got {[list(lo), list(hi)]}"
            )
        for label, point in (("start", self.start), ("goal", self.goal)):
            if point is not None and not all(
                a < p < b for a, p, b in zip(lo, point, hi, strict=True)
            ):
                raise ValueError(f"{label} {list(point)} lies outside the bounds")
        return self

    @property
    def bounds_array(self) -> np.ndarray:
        """float64 (2, 3): row 0 the minimum corner, row 1 the maximum corner [m]."""
        return np.asarray(self.bounds, dtype=np.float64)


def _describe(error: ValidationError) -> str:
    parts = []
    for e in error.errors():
        where = ".".join(str(x) for x in e["loc"]) or "(top level)"
        msg = e["msg"]
        if e["type"] == "missing":
            msg = f"missing field '{e['loc'][-1]}'"
        elif e["type"] == "extra_forbidden":
            msg = f"unknown field '{e['loc'][-1]}'"
        parts.append(f"{where}: {msg}")
    return "; ".join(parts)


def scene_from_dict(data: object, source: str = "<scene>") -> Scene:
    """Validate a decoded JSON value as a Scene; SceneError names ``source`` and each bad field."""
    try:
        return Scene.model_validate(data)
    except ValidationError as error:
        raise SceneError(f"{source}: {_describe(error)}") from None


def load_scene(path: str | Path) -> Scene:
    """Read a scene JSON file. Raises SceneError naming the file and the field that is wrong."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as error:
        raise SceneError(f"{path}: cannot read scene file: {error.strerror}") from None
    except UnicodeDecodeError as error:
        raise SceneError(
            f"{path}: not a JSON text file ({error.reason} at byte {error.start})"
        ) from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as error:
        raise SceneError(f"{path}: not valid JSON (line {error.lineno}: {error.msg})") from None
    return scene_from_dict(data, str(path))


def save_scene(scene: Scene, path: str | Path) -> None:
    """Write ``scene`` as indented JSON that load_scene reads back to an equal Scene."""
    Path(path).write_text(json.dumps(scene.model_dump(mode="json"), indent=1) + "\n")


class SceneConfig(_Strict):
    """Knobs of the procedural warehouse. Ranges are (min, max) drawn uniformly per seed."""

    length_m: tuple[float, float] = (18.0, 28.0)
    width_m: tuple[float, float] = (12.0, 18.0)
    height_m: tuple[float, float] = (4.5, 6.0)
    shelf_rows: tuple[int, int] = (2, 3)
    aisle_width_m: tuple[float, float] = (2.4, 3.5)
    shelf_height_m: tuple[float, float] = (2.2, 3.2)
    #: 0..1: share of shelf slots holding cargo and the number of loose pallets and boxes.
    clutter: float = Field(default=0.6, ge=0.0, le=1.0)
    #: 0..1: how many glass partitions, mirrors, glossy zones, windows and skylights.
    hazard_density: float = Field(default=0.6, ge=0.0, le=1.0)
    #: 0..1: chance of each of up to two glass rooms (an office walled in glass panes, with a
    #: doorway) on the open floor. 0, the default, draws nothing: older seeds keep their scenes.
    glass_room_p: float = Field(default=0.0, ge=0.0, le=1.0)
    pillar_spacing_m: float = Field(default=6.0, gt=1.0)
    lamp_spacing_m: float = Field(default=5.0, gt=1.0)
    lamp_intensity: float = Field(default=7.0, ge=0.0)

    @model_validator(mode="after")
    def _check(self) -> "SceneConfig":
        for name in (
            "length_m",
            "width_m",
            "height_m",
            "shelf_rows",
            "aisle_width_m",
            "shelf_height_m",
        ):
            lo, hi = getattr(self, name)
            if not 0 < lo <= hi:
                raise ValueError(f"{name} must be (min, max) with 0 < min <= max, got {(lo, hi)}")
        if self.length_m[0] < 10.0 or self.width_m[0] < 8.0:
            raise ValueError(
                "the warehouse needs length_m >= 10 and width_m >= 8 to fit its layout"
            )
        if self.height_m[0] < 3.0:
            raise ValueError(f"height_m must be at least 3 m, got {self.height_m}")
        return self


class _Builder:
    """Collects boxes for one generated scene; rounding keeps the JSON short and readable."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self.boxes: list[Box] = []
        self.lights: list[Light] = []

    def box(self, center, size, material: Material, yaw: float = 0.0) -> None:
        self.boxes.append(
            Box(
                center=tuple(round(float(c), 3) for c in center),
                size=tuple(round(float(s), 3) for s in size),
                yaw=round(float(yaw), 4),
                material=material,
            )
        )

    def light(self, position, intensity: float) -> None:
        pos = tuple(round(float(c), 3) for c in position)
        self.lights.append(Light(position=pos, intensity=round(float(intensity), 3)))

    def uniform(self, span: tuple[float, float]) -> float:
        return float(self.rng.uniform(span[0], span[1]))


def _shelf_unit(
    b: _Builder, x0: float, x1: float, y: float, depth: float, height: float, fill: float
) -> None:
    """A pallet rack along x from x0 to x1 centred on y: uprights, beams, decks and cargo."""
    levels = max(2, round(height / 1.0))
    post = 0.08
    for x in (x0 + post / 2, x1 - post / 2):
        for dy in (-depth / 2 + post / 2, depth / 2 - post / 2):
            b.box((x, y + dy, height / 2), (post, post, height), Material.DIFFUSE)
    for k in range(levels):
        z = 0.15 + k * (height - 0.2) / (levels - 1) if levels > 1 else 0.15
        b.box(((x0 + x1) / 2, y, z), (x1 - x0 - 2 * post, depth, 0.05), Material.DIFFUSE)
        if k == levels - 1:
            continue
        x = x0 + post + 0.05
        gap = (height - 0.2) / (levels - 1) - 0.15
        while x < x1 - post - 0.4:
            w = b.uniform((0.4, 1.1))
            w = min(w, x1 - post - 0.05 - x)
            if b.rng.random() < fill and w > 0.3:
                h = b.uniform((0.3, max(0.35, gap)))
                d = b.uniform((0.5, depth - 0.05))
                b.box(
                    (x + w / 2, y + b.uniform((-0.05, 0.05)), z + 0.025 + h / 2),
                    (w, d, h),
                    Material.DIFFUSE,
                )
            x += w + 0.05


def room_walls(
    cx: float, cy: float, sx: float, sy: float
) -> list[tuple[bool, float, float, float]]:
    """The four walls of a room of size (sx, sy) centred on (cx, cy), south, east, north, west:
    each (runs along x, its fixed coordinate, where it starts, how long it is) [m]."""
    x0, y0 = cx - sx / 2, cy - sy / 2
    return [
        (True, y0, x0, sx),
        (False, x0 + sx, y0, sy),
        (True, y0 + sy, x0, sx),
        (False, x0, y0, sy),
    ]


def _glass_room(b: _Builder, place, hall_height: float, open_width: float) -> None:
    """A room walled in floor-to-head glass panes between thin posts, on the open floor.

    One wall has a doorway: an open gap, or a closed glass door under a solid transom. Inside,
    often a desk. ``place(sx, sy)`` reserves a free rectangle and returns its centre (or None)."""
    sx = b.uniform((3.5, 6.0))
    sy = b.uniform((3.0, max(3.0, min(6.0, open_width - 0.9))))
    spot = place(sx, sy)
    if spot is None:
        return
    cx, cy = spot
    pane_h = b.uniform((2.2, min(3.0, hall_height - 0.5)))
    door_wall = int(b.rng.integers(0, 4))
    door_open = bool(b.rng.random() < 0.6)
    post = 0.06
    for k, (along_x, fixed, lo, length) in enumerate(room_walls(cx, cy, sx, sy)):
        spans = [(lo, lo + length)]
        if k == door_wall:
            door_w = b.uniform((1.0, 1.4)) if door_open else 0.95
            at = lo + b.uniform((0.4 + door_w / 2, length - 0.4 - door_w / 2))
            spans = [(lo, at - door_w / 2), (at + door_w / 2, lo + length)]
            door = (at, fixed) if along_x else (fixed, at)
            thin = (door_w, 0.12) if along_x else (0.12, door_w)
            b.box((door[0], door[1], (2.1 + pane_h) / 2), (*thin, pane_h - 2.1), Material.DIFFUSE)
            if not door_open:
                leaf = (door_w - 0.04, 0.02) if along_x else (0.02, door_w - 0.04)
                b.box((door[0], door[1], 1.05), (*leaf, 2.1), Material.GLASS)
        for a, c in spans:
            panes = max(1, round((c - a) / b.uniform((1.0, 1.6))))
            pane_w = (c - a) / panes
            for i in range(panes):
                t = a + (i + 0.5) * pane_w
                centre = (t, fixed) if along_x else (fixed, t)
                size = (pane_w - post, 0.02, pane_h) if along_x else (0.02, pane_w - post, pane_h)
                b.box((centre[0], centre[1], pane_h / 2), size, Material.GLASS)
            for i in range(panes + 1):
                t = a + i * pane_w
                centre = (t, fixed) if along_x else (fixed, t)
                b.box((centre[0], centre[1], pane_h / 2), (post, post, pane_h), Material.DIFFUSE)
    if b.rng.random() < 0.7:
        w, d = min(b.uniform((1.2, 2.2)), sx - 1.4), b.uniform((0.7, 1.0))
        shift = (b.uniform((-0.4, 0.4)) * (sx - w) / 2, b.uniform((-0.4, 0.4)) * (sy - d) / 2)
        b.box((cx + shift[0], cy + shift[1], 0.38), (w, d, 0.76), Material.DIFFUSE)


def _free(
    rect: tuple[float, float, float, float], taken: list[tuple[float, float, float, float]]
) -> bool:
    x0, y0, x1, y1 = rect
    return all(x1 <= a0 or x0 >= a1 or y1 <= b0 or y0 >= b1 for a0, b0, a1, b1 in taken)


class _Hall:
    """What the steps of generate_scene share: the builder and its random stream, the hall's
    size, which side holds the shelves, the open floor's y span, and the footprints taken."""

    def __init__(self, rng: np.random.Generator, cfg: SceneConfig) -> None:
        self.rng, self.cfg = rng, cfg
        self.b = _Builder(rng)
        self.length = self.b.uniform(cfg.length_m)
        self.width = self.b.uniform(cfg.width_m)
        self.height = self.b.uniform(cfg.height_m)
        self.shelves_high = False
        self.open_lo, self.open_hi = 0.0, 0.0
        self.taken: list[tuple[float, float, float, float]] = []

    def uniform(self, span: tuple[float, float]) -> float:
        return self.b.uniform(span)

    def open_y(self, half: float) -> float:
        """A y on the open floor for something ``half`` wide either side of it."""
        return self.uniform((self.open_lo + half, max(self.open_lo + half, self.open_hi - half)))

    def place(self, sx: float, sy: float, tries: int = 30) -> tuple[float, float] | None:
        """The centre of a free (sx, sy) footprint [m] on the open floor, 0.4 m clear of every
        taken one (then taken too); None after ``tries`` draws."""
        for _ in range(tries):
            cx = self.uniform((1.0 + sx / 2, self.length - 1.0 - sx / 2))
            cy = self.open_y(sy / 2)
            rect = (cx - sx / 2 - 0.4, cy - sy / 2 - 0.4, cx + sx / 2 + 0.4, cy + sy / 2 + 0.4)
            if _free(rect, self.taken):
                self.taken.append(rect)
                return cx, cy
        return None


def generate_scene(seed: int, config: SceneConfig | None = None) -> Scene:
    """A procedural warehouse, the same for the same (seed, config).

    Layout: shelf rows along x on one side, an open floor on the other with pillars, pallets,
    glass partitions with a glass door, mirror panels, glossy floor zones; windows on the walls,
    skylights and lamps on the ceiling. The steps draw from one random stream in this order."""
    cfg = config or SceneConfig()
    hall = _Hall(np.random.default_rng(seed), cfg)
    _shelf_rows(hall)
    rooms = _glass_rooms(hall)
    _pillars(hall, rooms)
    _glass_partitions(hall)
    _glass_door_wall(hall)
    _mirrors(hall)
    _glossy_floors(hall)
    _windows_and_skylights(hall)
    _lamps(hall)
    _pallets(hall)
    scene = Scene(
        name=f"warehouse_{seed}",
        bounds=(
            (0.0, 0.0, 0.0),
            (round(hall.length, 3), round(hall.width, 3), round(hall.height, 3)),
        ),
        boxes=hall.b.boxes,
        lights=hall.b.lights,
    )
    logger.debug(
        "generated %s: %d boxes, %d lights", scene.name, len(scene.boxes), len(scene.lights)
    )
    return scene


def _shelf_rows(hall: _Hall) -> None:
    """Shelves along x on one side (y high or y low), leaving an open floor of at least ~40 %
    of the width; sets the hall's open floor."""
    cfg, rng, width = hall.cfg, hall.rng, hall.width
    rows = int(rng.integers(cfg.shelf_rows[0], cfg.shelf_rows[1] + 1))
    hall.shelves_high = bool(rng.random() < 0.5)
    aisle = hall.uniform(cfg.aisle_width_m)
    depth = 1.0
    max_rows = int((width * 0.6 - 1.0) // (depth + aisle))
    rows = max(1, min(rows, max_rows))
    for r in range(rows):
        offset = 1.0 + aisle / 2 + depth / 2 + r * (depth + aisle) if r else 1.2 + depth / 2
        y = width - offset if hall.shelves_high else offset
        x = 1.5
        shelf_h = hall.uniform(cfg.shelf_height_m)
        while x < hall.length - 3.0:
            unit = hall.uniform((2.0, 3.0))
            if x + unit > hall.length - 1.5:
                break
            _shelf_unit(hall.b, x, x + unit, y, depth, shelf_h, cfg.clutter)
            x += unit
            if rng.random() < 0.25:
                x += hall.uniform((2.0, 3.0))  # a cross aisle
        hall.taken.append((1.4, y - depth / 2 - 0.3, x + 0.1, y + depth / 2 + 0.3))
    if hall.shelves_high:
        shelf_edge = width - (1.0 + rows * (depth + aisle))
        hall.open_lo, hall.open_hi = 0.6, shelf_edge - 0.6
    else:
        shelf_edge = 1.0 + rows * (depth + aisle)
        hall.open_lo, hall.open_hi = shelf_edge + 0.6, width - 0.6


def _glass_rooms(hall: _Hall) -> list[tuple[float, float, float, float]]:
    """Up to two glass rooms on the open floor, placed before the pillars while the floor is
    empty; their footprints (a pillar is left out where a room stands). Views from inside look
    out through panes on every side: the hardest case for the reliability student."""
    rooms: list[tuple[float, float, float, float]] = []
    if hall.cfg.glass_room_p > 0:
        for _ in range(2):
            if hall.rng.random() < hall.cfg.glass_room_p:
                before = len(hall.taken)
                _glass_room(hall.b, hall.place, hall.height, hall.open_hi - hall.open_lo)
                rooms.extend(hall.taken[before:])
    return rooms


def _pillars(hall: _Hall, rooms: list[tuple[float, float, float, float]]) -> None:
    """Pillars on a grid along the open floor, except inside a glass room."""
    nx = max(1, int(hall.length // hall.cfg.pillar_spacing_m))
    for i in range(1, nx + 1):
        px = i * hall.length / (nx + 1)
        py = (hall.open_lo + hall.open_hi) / 2 + hall.uniform((-0.5, 0.5))
        if not _free((px - 0.2, py - 0.2, px + 0.2, py + 0.2), rooms):
            continue
        hall.b.box((px, py, hall.height / 2), (0.4, 0.4, hall.height), Material.DIFFUSE)
        hall.taken.append((px - 0.5, py - 0.5, px + 0.5, py + 0.5))


def _glass_partitions(hall: _Hall) -> None:
    """Lines of glass panes between thin posts, sometimes across the open floor."""
    b, rng = hall.b, hall.rng
    for _ in range(1 + round(hall.cfg.hazard_density * 3)):
        panes = int(rng.integers(1, 4))
        pane_w = hall.uniform((1.0, 1.6))
        total = panes * pane_w
        along_x = bool(rng.random() < 0.5)
        sx, sy = (total, 0.1) if along_x else (0.1, min(total, hall.open_hi - hall.open_lo - 0.2))
        if not along_x:
            panes = max(1, int(sy // pane_w))
            total = panes * pane_w
            sy = total
        spot = hall.place(sx, sy)
        if spot is None:
            continue
        cx, cy = spot
        pane_h = hall.uniform((2.0, min(3.0, hall.height - 0.5)))
        for k in range(panes):
            t = -total / 2 + (k + 0.5) * pane_w
            c = (cx + t, cy) if along_x else (cx, cy + t)
            size = (pane_w - 0.06, 0.02, pane_h) if along_x else (0.02, pane_w - 0.06, pane_h)
            b.box((c[0], c[1], pane_h / 2), size, Material.GLASS)
        for k in range(panes + 1):
            t = -total / 2 + k * pane_w
            c = (cx + t, cy) if along_x else (cx, cy + t)
            b.box((c[0], c[1], pane_h / 2), (0.05, 0.05, pane_h), Material.DIFFUSE)


def _glass_door_wall(hall: _Hall) -> None:
    """Sometimes a wall segment with a closed glass door across part of the open floor."""
    if hall.rng.random() >= 0.3 + 0.6 * hall.cfg.hazard_density:
        return
    spot = hall.place(3.2, 0.2)
    if spot is None:
        return
    b, (cx, cy) = hall.b, spot
    door_h = 2.1
    for side in (-1, 1):
        b.box((cx + side * 1.05, cy, 1.2), (1.1, 0.12, 2.4), Material.DIFFUSE)
    b.box((cx, cy, door_h / 2 + 0.01), (0.98, 0.02, door_h), Material.GLASS)
    b.box((cx, cy, (door_h + 2.4) / 2 + 0.01), (1.0, 0.12, 2.4 - door_h), Material.DIFFUSE)


def _mirrors(hall: _Hall) -> None:
    """Mirror panels on the walls (facing in) and free-standing."""
    b, rng = hall.b, hall.rng
    for _ in range(round(hall.cfg.hazard_density * 3)):
        w, h = hall.uniform((1.0, 2.0)), hall.uniform((1.5, 2.2))
        z = 0.3 + h / 2
        wall = int(rng.integers(0, 3))
        if wall == 0:
            y = 0.015 if hall.shelves_high else hall.width - 0.015
            b.box((hall.uniform((1.5, hall.length - 1.5)), y, z), (w, 0.02, h), Material.MIRROR)
        elif wall == 1:
            b.box((0.015, hall.open_y(w / 2), z), (0.02, w, h), Material.MIRROR)
        else:
            spot = hall.place(w, 0.1)
            if spot is not None:
                yaw = hall.uniform((-0.4, 0.4))
                b.box((spot[0], spot[1], z), (w, 0.02, h), Material.MIRROR, yaw=yaw)


def _glossy_floors(hall: _Hall) -> None:
    """Glossy floor zones (polished concrete, spills)."""
    for _ in range(round(hall.cfg.hazard_density * 3)):
        sx = hall.uniform((1.5, 5.0))
        sy = hall.uniform((1.0, min(4.0, hall.open_hi - hall.open_lo)))
        cx = hall.uniform((sx / 2 + 0.2, hall.length - sx / 2 - 0.2))
        cy = hall.open_y(sy / 2)
        hall.b.box((cx, cy, 0.005), (sx, sy, 0.01), Material.GLOSSY)


def _windows_and_skylights(hall: _Hall) -> None:
    """Bright windows on the end walls and the open side wall, skylights in the ceiling."""
    b, rng, length, width = hall.b, hall.rng, hall.length, hall.width
    hz = hall.cfg.hazard_density
    for _ in range(round(hz * 3)):
        w, h = hall.uniform((1.2, 3.0)), hall.uniform((0.8, 1.5))
        z = hall.uniform((1.8, hall.height - h / 2 - 0.3))
        choice = int(rng.integers(0, 3))
        if choice == 0:
            b.box((0.025, hall.open_y(w / 2), z), (0.05, w, h), Material.EMITTER)
        elif choice == 1:
            b.box((length - 0.025, hall.open_y(w / 2), z), (0.05, w, h), Material.EMITTER)
        else:
            y = 0.025 if hall.shelves_high else width - 0.025
            b.box((hall.uniform((w, length - w)), y, z), (w, 0.05, h), Material.EMITTER)
    for _ in range(round(hz * 2)):
        b.box(
            (
                hall.uniform((2.0, length - 2.0)),
                hall.uniform((2.0, width - 2.0)),
                hall.height - 0.025,
            ),
            (hall.uniform((1.0, 2.5)), hall.uniform((1.0, 2.5)), 0.05),
            Material.EMITTER,
        )


def _lamps(hall: _Hall) -> None:
    """A point light and a small emitting tube below the ceiling, on a grid."""
    lx = max(1, int(hall.length // hall.cfg.lamp_spacing_m))
    ly = max(1, int(hall.width // hall.cfg.lamp_spacing_m))
    for i in range(lx):
        for j in range(ly):
            x = (i + 0.5) * hall.length / lx
            y = (j + 0.5) * hall.width / ly
            z = hall.height - 0.3
            hall.b.light((x, y, z - 0.05), hall.cfg.lamp_intensity)
            hall.b.box((x, y, z), (0.8, 0.12, 0.05), Material.EMITTER)


def _pallets(hall: _Hall) -> None:
    """Loose pallets, most with cargo, on the open floor."""
    b, rng = hall.b, hall.rng
    for _ in range(round(hall.cfg.clutter * 6)):
        yaw = float(rng.choice([0.0, math.pi / 2])) + hall.uniform((-0.2, 0.2))
        spot = hall.place(1.4, 1.4)
        if spot is None:
            continue
        cx, cy = spot
        b.box((cx, cy, 0.075), (1.2, 0.8, 0.15), Material.DIFFUSE, yaw=yaw)
        if rng.random() < 0.8:
            h = hall.uniform((0.4, 1.4))
            size = (hall.uniform((0.8, 1.15)), hall.uniform((0.6, 0.78)), h)
            b.box((cx, cy, 0.15 + h / 2), size, Material.DIFFUSE, yaw=yaw)
