"""Scene files: round trips, errors that name the field and the file, the seeded generator."""

import json
from pathlib import Path

import numpy as np
import pytest

from trustnav_sim.materials import MATERIAL_IDS, MATERIAL_NAMES, Material
from trustnav_sim.scene import (
    SceneConfig,
    SceneError,
    generate_scene,
    load_scene,
    save_scene,
)

PACKAGED = Path(__file__).parents[2] / "sim" / "trustnav_sim" / "scenes"

MINIMAL = {
    "name": "tiny",
    "bounds": [[0, 0, 0], [5, 4, 3]],
    "boxes": [{"center": [2, 2, 0.5], "size": [1, 1, 1], "yaw": 0.3, "material": "glass"}],
    "lights": [{"position": [2, 2, 2.8], "intensity": 3}],
}


def write(tmp_path: Path, data) -> Path:
    path = tmp_path / "scene.json"
    path.write_text(json.dumps(data))
    return path


def test_minimal_file_loads_and_round_trips(tmp_path):
    scene = load_scene(write(tmp_path, MINIMAL))
    assert scene.boxes[0].material is Material.GLASS
    assert scene.boxes[0].yaw == pytest.approx(0.3)
    out = tmp_path / "again.json"
    save_scene(scene, out)
    assert load_scene(out) == scene


def test_generated_scene_round_trips(tmp_path):
    scene = generate_scene(3)
    save_scene(scene, tmp_path / "g.json")
    assert load_scene(tmp_path / "g.json") == scene


@pytest.mark.parametrize("path", sorted(PACKAGED.glob("*.json")), ids=lambda p: p.stem)
def test_packaged_scenes_load_and_have_every_hazard(path):
    scene = load_scene(path)
    materials = {b.material for b in scene.boxes}
    assert {Material.GLASS, Material.MIRROR, Material.EMITTER, Material.DIFFUSE} <= materials


def test_at_least_three_hand_written_scenes():
    assert len(list(PACKAGED.glob("*.json"))) >= 3


def test_missing_field_names_field_and_file(tmp_path):
    data = json.loads(json.dumps(MINIMAL))
    del data["boxes"][0]["material"]
    path = write(tmp_path, data)
    with pytest.raises(SceneError) as info:
        load_scene(path)
    assert "missing field 'material'" in str(info.value)
    assert "boxes.0" in str(info.value)
    assert str(path) in str(info.value)


def test_missing_top_level_field(tmp_path):
    data = {k: v for k, v in MINIMAL.items() if k != "lights"}
    with pytest.raises(SceneError, match="missing field 'lights'"):
        load_scene(write(tmp_path, data))


def test_unknown_field_names_field(tmp_path):
    data = json.loads(json.dumps(MINIMAL))
    data["boxes"][0]["colour"] = "red"
    with pytest.raises(SceneError, match=r"boxes\.0\.colour: unknown field 'colour'"):
        load_scene(write(tmp_path, data))


def test_bad_material_and_values(tmp_path):
    data = json.loads(json.dumps(MINIMAL))
    data["boxes"][0]["material"] = "velvet"
    with pytest.raises(SceneError, match=r"boxes\.0\.material"):
        load_scene(write(tmp_path, data))
    data["boxes"][0]["material"] = "none"
    with pytest.raises(SceneError, match="material 'none'"):
        load_scene(write(tmp_path, data))
    data = json.loads(json.dumps(MINIMAL))
    data["boxes"][0]["size"] = [1, 0, 1]
    with pytest.raises(SceneError, match="size must be positive"):
        load_scene(write(tmp_path, data))
    data = json.loads(json.dumps(MINIMAL))
    data["bounds"] = [[0, 0, 0], [5, -1, 3]]
    with pytest.raises(SceneError, match="min < max"):
        load_scene(write(tmp_path, data))
    data = json.loads(json.dumps(MINIMAL))
    data["lights"][0]["intensity"] = -1
    with pytest.raises(SceneError, match=r"lights\.0\.intensity"):
        load_scene(write(tmp_path, data))


def test_not_json_and_missing_file(tmp_path):
    path = tmp_path / "broken.json"
    path.write_text("{ not json")
    with pytest.raises(SceneError, match=r"broken\.json: not valid JSON"):
        load_scene(path)
    with pytest.raises(SceneError, match="cannot read"):
        load_scene(tmp_path / "absent.json")


def test_generator_is_deterministic_per_seed():
    assert generate_scene(11) == generate_scene(11)
    assert generate_scene(11) != generate_scene(12)


def test_generated_scene_has_warehouse_and_hazards():
    scene = generate_scene(0)
    materials = [b.material for b in scene.boxes]
    for m in (Material.GLASS, Material.MIRROR, Material.GLOSSY, Material.EMITTER):
        assert m in materials, m
    assert materials.count(Material.DIFFUSE) > 40  # racks, cargo, pillars, pallets
    assert scene.lights
    lo, hi = scene.bounds_array
    for b in scene.boxes:
        assert all(lo[i] - 1e-6 <= b.center[i] <= hi[i] + 1e-6 for i in range(3)), b


def test_hazard_density_knob():
    def hazards(density: float) -> int:
        scene = generate_scene(4, SceneConfig(hazard_density=density))
        return sum(
            b.material in (Material.GLASS, Material.MIRROR, Material.GLOSSY) for b in scene.boxes
        )

    assert hazards(1.0) > hazards(0.0)


def test_config_rejects_bad_knobs():
    with pytest.raises(ValueError, match="length_m"):
        SceneConfig(length_m=(20.0, 10.0))
    with pytest.raises(ValueError, match="clutter"):
        SceneConfig(clutter=2.0)


def test_material_tables_agree():
    assert MATERIAL_IDS[Material.NONE] == 0
    assert len(set(MATERIAL_IDS.values())) == len(MATERIAL_IDS)
    for m, i in MATERIAL_IDS.items():
        assert MATERIAL_NAMES[i] == m.value


def test_glass_rooms_are_off_by_default_and_walled_in_glass_when_on():
    plain = generate_scene(7)
    assert generate_scene(7, SceneConfig(glass_room_p=0.0)) == plain
    with_rooms = generate_scene(7, SceneConfig(glass_room_p=1.0))
    glass = [b for b in with_rooms.boxes if b.material is Material.GLASS]
    assert len(glass) >= len([b for b in plain.boxes if b.material is Material.GLASS]) + 8


@pytest.mark.parametrize("seed", range(8))
def test_a_glass_room_closes_every_wall_but_its_doorway(seed):
    from trustnav_sim.scene import _Builder, _glass_room

    spots = []

    def place(sx, sy):
        spots.append((sx, sy))
        return 10.0, 10.0

    builder = _Builder(np.random.default_rng(seed))
    _glass_room(builder, place, hall_height=5.0, open_width=8.0)
    ((sx, sy),) = spots
    # Walk each wall at head height (1.5 m) in 1 cm steps: a point is closed when a pane, a post or
    # a glass door leaf covers it. Exactly one wall has a doorway, an opening 0.9-1.4 m wide
    # (open) or covered only by the glass door (closed).
    open_lengths = []
    for wall_y in (10.0 - sy / 2, 10.0 + sy / 2):
        xs = np.arange(10.0 - sx / 2 + 0.04, 10.0 + sx / 2 - 0.04, 0.01)
        open_lengths.append(_gap(builder.boxes, xs, wall_y, along_x=True))
    for wall_x in (10.0 - sx / 2, 10.0 + sx / 2):
        ys = np.arange(10.0 - sy / 2 + 0.04, 10.0 + sy / 2 - 0.04, 0.01)
        open_lengths.append(_gap(builder.boxes, ys, wall_x, along_x=False))
    door_leaves = sum(
        b.material is Material.GLASS and b.size[2] == pytest.approx(2.1) for b in builder.boxes
    )
    walls_with_a_gap = [g for g in open_lengths if g > 0]
    if door_leaves:
        assert walls_with_a_gap == [], open_lengths
    else:
        assert len(walls_with_a_gap) == 1 and 0.9 <= walls_with_a_gap[0] <= 1.45, open_lengths
    # Every pane but a door leaf reaches above head height.
    panes = [
        b for b in builder.boxes if b.material is Material.GLASS and b.size[2] != pytest.approx(2.1)
    ]
    assert panes and all(b.size[2] >= 2.2 - 1e-6 for b in panes)


def _gap(boxes, positions, fixed: float, along_x: bool) -> float:
    """Length [m] of the wall line not covered by any box at 1.5 m height."""
    covered = np.zeros(len(positions), dtype=bool)
    for b in boxes:
        if b.material is Material.DIFFUSE and b.size[2] < 2.0 and b.center[2] < 1.0:
            continue  # the desk
        (cx, cy, cz), (wx, wy, wz) = b.center, b.size
        if not cz - wz / 2 <= 1.5 <= cz + wz / 2:
            continue
        lo_a, hi_a, lo_f, hi_f = (
            (cx - wx / 2, cx + wx / 2, cy - wy / 2, cy + wy / 2)
            if along_x
            else (cy - wy / 2, cy + wy / 2, cx - wx / 2, cx + wx / 2)
        )
        if lo_f - 1e-6 <= fixed <= hi_f + 1e-6:
            covered |= (positions >= lo_a - 1e-6) & (positions <= hi_a + 1e-6)
    return float((~covered).sum() * 0.01)
