"""The material teacher: low on glass, mirrors, gloss and glare, high elsewhere, soft at borders."""

import numpy as np
import pytest

from trustnav_schemas.concepts import TAU_HARD, TAU_SOFT
from trustnav_sim.materials import MATERIAL_IDS, Material
from trustnav_sim.render import Renderer
from trustnav_sim.teacher import MaterialTeacher

H, W = 60, 80


def labels() -> np.ndarray:
    m = np.full((H, W), MATERIAL_IDS[Material.DIFFUSE], np.uint8)
    m[10:30, 5:25] = MATERIAL_IDS[Material.GLASS]
    m[10:30, 50:70] = MATERIAL_IDS[Material.MIRROR]
    m[45:55, 30:50] = MATERIAL_IDS[Material.GLOSSY]
    return m


def test_low_on_hazards_high_on_diffuse():
    rgb = np.full((H, W, 3), 120, np.uint8)
    m = MaterialTeacher().reliability(rgb, None, labels())
    assert m.shape == (H, W) and m.dtype == np.float32
    assert m.min() >= 0.0 and m.max() <= 1.0
    assert m[20, 15] <= TAU_HARD and m[20, 60] <= TAU_HARD and m[50, 40] <= TAU_HARD
    assert m[5, 40] == pytest.approx(1.0)  # plain diffuse, far from any hazard


def test_borders_are_soft():
    rgb = np.full((H, W, 3), 120, np.uint8)
    m = MaterialTeacher().reliability(rgb, None, labels())
    ramp = m[20, 24:30]  # leaving the glass to the right
    assert ramp[0] < ramp[-1]
    assert np.any((ramp > 0.05) & (ramp < 0.95))


def test_overexposure_from_saturation_and_from_the_image():
    material = np.full((H, W), MATERIAL_IDS[Material.DIFFUSE], np.uint8)
    rgb = np.full((H, W, 3), 120, np.uint8)
    saturation = np.zeros((H, W), np.float32)
    saturation[20:40, 20:40] = 1.0
    teacher = MaterialTeacher()
    assert teacher.reliability(rgb, None, material, saturation)[30, 30] <= TAU_HARD
    rgb[20:40, 20:40] = 255  # no saturation given: clipped pixels of the image count
    assert teacher.reliability(rgb, None, material)[30, 30] <= TAU_HARD
    assert teacher.reliability(np.full((H, W, 3), 120, np.uint8), None, material)[30, 30] == 1.0


def test_needs_material_and_matching_shapes():
    teacher = MaterialTeacher()
    rgb = np.zeros((H, W, 3), np.uint8)
    with pytest.raises(ValueError, match="material"):
        teacher.reliability(rgb)
    with pytest.raises(ValueError, match="does not match"):
        teacher.reliability(rgb, None, np.zeros((H + 1, W), np.uint8))
    assert teacher.name == "material"


def test_on_a_rendered_glass_view(glass_scene, small_camera):
    from trustnav_schemas.geometry import optical_pose

    obs = Renderer(glass_scene, small_camera).observe(optical_pose((0.0, 0.0, 1.5), 0.6))
    m = MaterialTeacher().reliability(obs.rgb, obs.depth_stereo, obs.material, obs.saturation)
    glass = obs.material == MATERIAL_IDS[Material.GLASS]
    assert np.median(m[glass]) <= TAU_HARD
    assert np.median(m[~glass]) > 0.6


def test_glossy_lands_in_the_soft_layer_and_glass_in_the_hard_one():
    material = np.full((40, 60), MATERIAL_IDS[Material.DIFFUSE], dtype=np.uint8)
    material[:, :20] = MATERIAL_IDS[Material.GLOSSY]
    material[:, 40:] = MATERIAL_IDS[Material.GLASS]
    rgb = np.full((40, 60, 3), 120, dtype=np.uint8)
    m = MaterialTeacher(border_frac=0.0).reliability(rgb, material=material)
    assert TAU_HARD < m[20, 5] <= TAU_SOFT
    assert m[20, 50] <= TAU_HARD
    assert m[20, 30] == 1.0
