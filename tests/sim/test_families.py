"""Procedural scene families: valid, deterministic per seed, sized for 6-15 m flights, carrying
their family's hazards, flyable at 1.5 m, lit; and the reserved evaluation seed ranges."""

import math

import numpy as np
import pytest
from scipy import ndimage

from trustnav_sim.families import (
    FAMILIES,
    HELDOUT_SEEDS,
    VALIDATION_SEEDS,
    generate_family_scene,
    reserved_seed_problem,
)
from trustnav_sim.materials import Material
from trustnav_sim.scene import Scene, scene_from_dict
from trustnav_sim.truth import TrueDistanceField

G, M, S, E = Material.GLASS, Material.MIRROR, Material.GLOSSY, Material.EMITTER
#: Hazards every scene of a family has (all of them), and those it has some of (any).
FAMILY_HAZARDS: dict[str, tuple[set[Material], set[Material]]] = {
    "aisle_end": (set(), {G, M}),
    "glass_office": ({G}, {G}),
    "side_partition": ({G}, {G}),
    "glare_hall": ({E, S, G}, {E}),
    "skylight": ({E, S}, {E}),
    "low_ceiling": ({G, M}, {G}),
    "mixed_clutter": ({G, M, S, E}, {G}),
}
SEEDS = (0, 1, 7, HELDOUT_SEEDS.start + 3)


def test_family_names_are_the_seven_in_order():
    assert FAMILIES == (
        "aisle_end",
        "glass_office",
        "side_partition",
        "glare_hall",
        "skylight",
        "low_ceiling",
        "mixed_clutter",
    )
    assert set(FAMILY_HAZARDS) == set(FAMILIES)


@pytest.mark.parametrize("family", FAMILIES)
def test_family_scenes_are_valid_deterministic_and_carry_their_hazards(family):
    scenes = [generate_family_scene(family, seed) for seed in SEEDS]
    for seed, scene in zip(SEEDS, scenes, strict=True):
        assert scene == generate_family_scene(family, seed)
        assert scene.name == f"{family}_{seed}"
        assert scene.start is None and scene.goal is None
        assert scene_from_dict(scene.model_dump(mode="json")) == scene  # survives its JSON
        lo, hi = scene.bounds_array
        size = hi - lo
        assert 12.0 <= size[0] <= 22.0 and 6.0 <= size[1] <= 14.0, size
        heights = (2.4, 3.0) if family == "low_ceiling" else (4.0, 6.0)
        assert heights[0] <= size[2] <= heights[1], size
        for box in scene.boxes:
            assert np.all(np.asarray(box.center) > lo - 1e-6), box
            assert np.all(np.asarray(box.center) < hi + 1e-6), box
        assert scene.lights and all(lo[2] < light.position[2] < hi[2] for light in scene.lights)
        materials = {box.material for box in scene.boxes}
        every, some = FAMILY_HAZARDS[family]
        assert every <= materials and some & materials, (scene.name, materials)
    assert len({s.model_dump_json() for s in scenes}) == len(scenes)  # seeds differ, scenes differ
    other = generate_family_scene(FAMILIES[(FAMILIES.index(family) + 1) % len(FAMILIES)], SEEDS[0])
    assert other.boxes != scenes[0].boxes


@pytest.mark.parametrize("family", FAMILIES)
def test_flight_altitude_is_mostly_free_and_connected(family):
    """At 1.5 m, most of the floor keeps the expert's 0.35 m from true geometry, and all of that
    but rooms behind closed glass doors is one region (no layout walls a part of the hall off)."""
    for seed in (0, 3):
        scene = generate_family_scene(family, seed)
        lo, hi = scene.bounds_array
        res = 0.2
        shape = (int((hi[0] - lo[0]) / res), int((hi[1] - lo[1]) / res), 1)
        origin = (lo[0] + res / 2, lo[1] + res / 2, lo[2] + 1.5)
        free = TrueDistanceField(scene).grid(origin, res, shape)[:, :, 0] >= 0.35
        labels, n = ndimage.label(free, structure=np.ones((3, 3)))
        largest = np.bincount(labels.ravel())[1:].max()
        assert free.mean() > 0.5, (scene.name, free.mean())
        share = 0.6 if family == "glass_office" else 0.97
        assert largest >= share * free.sum(), (scene.name, n, largest / free.sum())


def test_renders_are_lit():
    from trustnav_schemas.geometry import optical_pose
    from trustnav_sim.camera import CameraModel
    from trustnav_sim.render import Renderer

    camera = CameraModel(width=64, height=48)
    for family in FAMILIES:
        scene = generate_family_scene(family, 2)
        lo, hi = scene.bounds_array
        position = np.array([lo[0] + 0.8, (lo[1] + hi[1]) / 2, 1.5])
        truth = TrueDistanceField(scene)
        while truth.distance(position[None])[0] < 0.3:  # step along the room's axis to free space
            position[0] += 0.3
        rgb = Renderer(scene, camera).observe(optical_pose(position, 0.0)).rgb
        assert 40 < rgb.mean() < 235, (family, rgb.mean())
        assert (rgb.max(axis=-1) < 15).mean() < 0.05, family


def test_unknown_family_and_bad_seed_are_refused():
    with pytest.raises(ValueError, match="known families: aisle_end, glass_office") as info:
        generate_family_scene("glass_maze", 0)
    assert all(name in str(info.value) for name in FAMILIES)
    with pytest.raises(ValueError, match="seed"):
        generate_family_scene("skylight", -1)


def test_reserved_ranges_and_their_sentences():
    assert range(1_000_000_000, 1_000_100_000) == VALIDATION_SEEDS
    assert range(1_000_100_000, 1_000_200_000) == HELDOUT_SEEDS
    for seed in (0, 42, 999_999_999, 1_000_200_000, 2**32 - 1):
        assert reserved_seed_problem(seed) is None
    for seed in (VALIDATION_SEEDS.start, 1_000_050_000, VALIDATION_SEEDS.stop - 1):
        problem = reserved_seed_problem(seed)
        assert problem and str(seed) in problem and "validation" in problem
        assert "1000000000..1000099999" in problem and "held-out" not in problem
    for seed in (HELDOUT_SEEDS.start, 1_000_100_005, HELDOUT_SEEDS.stop - 1):
        problem = reserved_seed_problem(seed)
        assert problem and str(seed) in problem and "held-out" in problem
        assert "1000100000..1000199999" in problem


def test_a_scene_is_an_ordinary_scene():
    """Family scenes go wherever a Scene goes: they are not a subclass with extra fields."""
    scene = generate_family_scene("aisle_end", 5)
    assert type(scene) is Scene
    assert all(math.isfinite(b.yaw) for b in scene.boxes)
