"""Scenario suites: which layouts, and which start/goal pairs in them, a run flies.

- ``heldout``: the procedural families of trustnav_sim.families from their reserved held-out seed
  range (which `trustnav dataset generate` refuses to train on): the test set. Measure on it
  once per release.
- ``val``: the same families from the reserved validation range: choose and tune here.
- ``tuned``: the hand-written scenes and the demo hall, each with its own start and goal: the
  scenes the stack was tuned on, reported apart.
- ``--scene-files DIR``: a user's scene JSONs; a file without start/goal gets sampled pairs.

Flights are numbered: flight i of a generated suite is pair i % K of layout i // K (K pairs per
layout), and layout j is family j % 7 with a seed drawn from the suite's range by (run seed, j),
so a longer run extends a shorter one with the same seed, and --seed draws other layouts.
"""

from __future__ import annotations

import hashlib
from dataclasses import asdict, dataclass
from pathlib import Path

from trustnav_sim.scene import Scene, SceneError, load_scene

SUITES = ("heldout", "val", "tuned")


class SuiteError(ValueError):
    """A suite, scene file or pair that cannot be flown; the message says which and why."""


@dataclass(frozen=True)
class LayoutSource:
    """How a worker rebuilds a layout: a generated family scene, a scene file, or the demo hall."""

    kind: str  # "family" | "file" | "demo"
    family: str
    seed: int = 0
    path: str = ""

    @property
    def layout_id(self) -> str:
        if self.kind == "file":
            return f"file-{Path(self.path).stem}"
        if self.kind == "demo":
            return f"demo_hall-{self.seed}"
        return f"{self.family}-{self.seed}"

    def load(self) -> Scene:
        if self.kind == "family":
            from trustnav_sim.families import generate_family_scene

            return generate_family_scene(self.family, self.seed)
        if self.kind == "demo":
            from trustnav.demo.world import demo_scene

            return demo_scene(self.seed)
        return load_scene(self.path)


@dataclass(frozen=True)
class FlightSpec:
    """One start/goal pair in one layout, ready to fly with any method."""

    flight_id: str
    suite: str
    family: str
    layout: LayoutSource
    start: tuple[float, float, float]
    goal: tuple[float, float, float]
    crosses: tuple[str, ...]
    expert_time_s: float
    expert_length_m: float

    def to_json(self) -> dict:
        return asdict(self)

    @classmethod
    def from_json(cls, data: dict) -> FlightSpec:
        data = dict(data)
        data["layout"] = LayoutSource(**data["layout"])
        for key in ("start", "goal", "crosses"):
            data[key] = tuple(data[key])
        return cls(**data)


def _draw(seed: int, *parts: object) -> int:
    digest = hashlib.sha256(repr((seed, *parts)).encode()).digest()
    return int.from_bytes(digest[:8], "little")


def layouts(suite: str, count: int, seed: int) -> list[LayoutSource]:
    """The first ``count`` layouts of a generated suite ('heldout' or 'val')."""
    from trustnav_sim.families import FAMILIES, HELDOUT_SEEDS, VALIDATION_SEEDS

    seeds = {"heldout": HELDOUT_SEEDS, "val": VALIDATION_SEEDS}[suite]
    out = []
    for j in range(count):
        family = FAMILIES[j % len(FAMILIES)]
        scene_seed = seeds.start + _draw(seed, suite, family, j // len(FAMILIES)) % len(seeds)
        out.append(LayoutSource("family", family, scene_seed))
    return out


def tuned_layouts() -> list[LayoutSource]:
    """The demo hall and the hand-written scenes shipped with the simulator."""
    scenes = Path(__import__("trustnav_sim").__file__).parent / "scenes"
    files = sorted(scenes.glob("*.json"))
    return [LayoutSource("demo", "demo_hall", 0)] + [
        LayoutSource("file", f.stem, path=str(f)) for f in files
    ]


def file_layouts(directory: Path) -> list[LayoutSource]:
    """Every *.json under ``directory``, each checked to parse (SuiteError naming the file)."""
    directory = Path(directory)
    if not directory.is_dir():
        raise SuiteError(f"--scene-files {directory}: not a directory")
    files = sorted(directory.glob("*.json"))
    if not files:
        raise SuiteError(f"--scene-files {directory}: no scene files (*.json)")
    out = []
    for f in files:
        try:
            load_scene(f)
        except SceneError as error:
            raise SuiteError(str(error)) from None
        out.append(LayoutSource("file", "scene-files", path=str(f.resolve())))
    return out


def layout_pairs(
    layout: LayoutSource, suite: str, pairs_per_scene: int, seed: int
) -> list[FlightSpec]:
    """The flights of one layout: its own start/goal when the scene has them, else
    ``pairs_per_scene`` sampled pairs (trustnav_sim.pairs). Runs in a worker (seconds)."""
    from trustnav_sim.pairs import expert_reference, sample_pairs

    scene = layout.load()
    specs = []
    if scene.start is not None and scene.goal is not None:
        reference = expert_reference(scene, scene.start, scene.goal)
        if reference is None:
            raise SuiteError(f"{layout.layout_id}: the expert finds no way from start to goal")
        pairs = [(scene.start, scene.goal, (), *reference)]
    else:
        sampled = sample_pairs(scene, pairs_per_scene, _draw(seed, layout.layout_id) % 2**31)
        pairs = [(p.start, p.goal, p.crosses, p.expert_length_m, p.expert_time_s) for p in sampled]
    for k, (start, goal, crosses, length, duration) in enumerate(pairs):
        specs.append(
            FlightSpec(
                flight_id=f"{suite}-{layout.layout_id}-p{k}",
                suite=suite,
                family=layout.family,
                layout=layout,
                start=tuple(float(v) for v in start),
                goal=tuple(float(v) for v in goal),
                crosses=tuple(crosses),
                expert_time_s=round(float(duration), 3),
                expert_length_m=round(float(length), 3),
            )
        )
    return specs
