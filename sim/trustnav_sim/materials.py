"""The surface materials of the simulated warehouse and their integer ids.

One table shared by scene files (names), the renderer (optics), material images (ids) and the
material teacher, so that id 2 means glass everywhere a material image is read."""

from enum import StrEnum


class Material(StrEnum):
    """What a surface does to light. NONE marks pixels whose ray hit nothing (never in a scene)."""

    NONE = "none"
    DIFFUSE = "diffuse"
    GLASS = "glass"
    MIRROR = "mirror"
    GLOSSY = "glossy"
    EMITTER = "emitter"


#: Material -> id stored in material.npy (uint8). 0 is "no hit".
MATERIAL_IDS: dict[Material, int] = {
    Material.NONE: 0,
    Material.DIFFUSE: 1,
    Material.GLASS: 2,
    Material.MIRROR: 3,
    Material.GLOSSY: 4,
    Material.EMITTER: 5,
}

#: id -> name, as written to meta.json "material_names".
MATERIAL_NAMES: dict[int, str] = {i: str(m) for m, i in MATERIAL_IDS.items()}

#: Materials a scene box may have (NONE is only for pixels that hit nothing).
SCENE_MATERIALS: tuple[Material, ...] = tuple(m for m in Material if m is not Material.NONE)
