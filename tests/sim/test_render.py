"""The renderer: shapes and conventions, and failures that emerge from the optics."""

import math

import numpy as np
import pytest

from trustnav_schemas.geometry import optical_pose
from trustnav_sim.camera import CameraModel, right_camera_pose
from trustnav_sim.materials import MATERIAL_IDS, Material
from trustnav_sim.render import Renderer
from trustnav_sim.stereo import StereoConfig, StereoMatcher

EYE = optical_pose((0.0, 0.0, 1.5), yaw=0.0)


def usable(renderer: Renderer, mask: np.ndarray) -> np.ndarray:
    """``mask`` without the left band that never has stereo depth."""
    band = renderer.stereo_config.num_disparities // renderer.stereo_config.scale
    out = mask.copy()
    out[:, :band] = False
    return out


def test_camera_pose_convention():
    T = optical_pose((1.0, 2.0, 3.0), yaw=math.pi / 2, pitch=0.3)
    np.testing.assert_allclose(T[:3, 3], [1.0, 2.0, 3.0])
    forward, right, down = T[:3, 2], T[:3, 0], T[:3, 1]
    assert forward[1] > 0.9 and forward[2] > 0.2  # yaw about +z from +x, pitch up
    np.testing.assert_allclose(right, [1.0, 0.0, 0.0], atol=1e-12)
    assert down[2] < 0
    np.testing.assert_allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-12)
    R = right_camera_pose(T, 0.095)
    np.testing.assert_allclose(R[:3, 3] - T[:3, 3], 0.095 * right, atol=1e-12)


def test_intrinsics_match_field_of_view():
    cam = CameraModel()
    fx, fy, cx, cy = cam.intrinsics()
    assert math.degrees(2 * math.atan(cam.width / 2 / fx)) == pytest.approx(87.0)
    assert math.degrees(2 * math.atan(cam.height / 2 / fy)) == pytest.approx(58.0)
    assert (cx, cy) == (159.5, 119.5)
    with pytest.raises(ValueError, match="hfov_deg"):
        CameraModel(hfov_deg=200.0)


def test_observation_shapes_and_dtypes(wall_scene, small_camera):
    renderer = Renderer(wall_scene, small_camera)
    obs = renderer.observe(EYE)
    h, w = small_camera.height, small_camera.width
    assert obs.rgb.shape == (h, w, 3) and obs.rgb.dtype == np.uint8
    for image in (obs.depth_stereo, obs.depth_true, obs.saturation):
        assert image.shape == (h, w) and image.dtype == np.float32
    assert obs.material.shape == (h, w) and obs.material.dtype == np.uint8
    assert obs.intrinsics == small_camera.intrinsics()
    assert obs.saturation.min() >= 0.0 and obs.saturation.max() <= 1.0
    band = renderer.stereo_config.num_disparities // renderer.stereo_config.scale
    assert np.isnan(obs.depth_stereo[:, :band]).all()
    assert obs.rgb.std() > 5  # textured, not flat grey


def test_same_pose_same_observation(wall_scene, small_camera):
    renderer = Renderer(wall_scene, small_camera)
    a, b = renderer.observe(EYE), renderer.observe(EYE)
    np.testing.assert_array_equal(a.rgb, b.rgb)
    np.testing.assert_array_equal(a.depth_stereo, b.depth_stereo)


def test_textured_wall_at_3m_is_accurate(wall_scene, small_camera):
    renderer = Renderer(wall_scene, small_camera)
    obs = renderer.observe(EYE)
    wall = usable(renderer, np.isclose(obs.depth_true, 3.0, atol=1e-3))
    assert wall.sum() > 0.3 * wall.size
    valid = wall & np.isfinite(obs.depth_stereo)
    assert valid.sum() > 0.8 * wall.sum()
    rel = np.abs(obs.depth_stereo[valid] - 3.0) / 3.0
    assert np.median(rel) < 0.05


def test_true_depth_is_z_depth_of_the_plane(wall_scene, small_camera):
    _, material = Renderer(wall_scene, small_camera).truth(EYE)
    depth, _ = Renderer(wall_scene, small_camera).truth(EYE)
    wall = material == MATERIAL_IDS[Material.DIFFUSE]
    assert np.isclose(depth[wall], 3.0, atol=1e-3).mean() > 0.4  # the wall face, at every angle


def test_stereo_looks_through_glass(glass_scene, small_camera):
    renderer = Renderer(glass_scene, small_camera)
    obs = renderer.observe(EYE)
    glass = usable(renderer, obs.material == MATERIAL_IDS[Material.GLASS])
    assert glass.sum() > 0.3 * glass.size
    np.testing.assert_allclose(np.median(obs.depth_true[glass]), 1.5, atol=0.05)  # glass is solid
    valid = glass & np.isfinite(obs.depth_stereo)
    assert valid.sum() > 0.5 * glass.sum()
    assert np.median(obs.depth_stereo[valid]) > 2.5  # the wall 1.5 m behind the pane
    background = renderer.background_depth(EYE)
    assert np.nanmedian(background[glass]) == pytest.approx(3.0, abs=0.05)


def test_stereo_sees_behind_a_mirror(mirror_scene, small_camera):
    renderer = Renderer(mirror_scene, small_camera)
    obs = renderer.observe(EYE)
    mirror = usable(renderer, obs.material == MATERIAL_IDS[Material.MIRROR])
    assert mirror.sum() > 0.3 * mirror.size
    valid = mirror & np.isfinite(obs.depth_stereo)
    assert valid.sum() > 0.3 * mirror.sum()
    # The room's back wall at x = -1 seen in a mirror at x = 2: a virtual image about 5 m away.
    assert np.median(obs.depth_stereo[valid] - obs.depth_true[valid]) > 1.0
    assert np.nanmedian(renderer.background_depth(EYE)[mirror]) == pytest.approx(5.0, abs=0.3)


def test_glare_is_mostly_invalid(emitter_scene, small_camera):
    renderer = Renderer(emitter_scene, small_camera)
    obs = renderer.observe(EYE)
    glare = usable(renderer, obs.material == MATERIAL_IDS[Material.EMITTER])
    assert glare.sum() > 0.3 * glare.size
    assert np.isnan(obs.depth_stereo[glare]).mean() > 0.5
    assert obs.saturation[glare].mean() > 0.9
    assert (obs.rgb[glare] >= 250).all(axis=-1).mean() > 0.9


def test_stereo_config_validation():
    with pytest.raises(ValueError, match="num_disparities"):
        StereoConfig(num_disparities=50)
    with pytest.raises(ValueError, match="block_size"):
        StereoConfig(block_size=4)
    with pytest.raises(ValueError, match="refine_iterations"):
        StereoConfig(refine_iterations=-1)
    assert StereoConfig(scale=2).num_disparities == 64  # 32 per unit of scale by default


def test_subpixel_refinement_removes_pixel_locking():
    """A textured pair shifted by fractional disparities: SGBM alone locks towards whole pixels,
    the refinement recovers the shift."""
    import cv2

    rng = np.random.default_rng(3)
    texture = cv2.GaussianBlur(rng.random((120, 400)).astype(np.float32), (0, 0), 1.2)
    texture = (texture - texture.min()) / np.ptp(texture) * 200 + 20
    left = texture[:, 40:360]
    ys, xs = np.mgrid[0:120, 0:320].astype(np.float32)
    errors = {}
    for iterations in (0, 1):
        matcher = StereoMatcher(StereoConfig(refine_iterations=iterations))
        err = []
        for shift in (6.25, 9.5, 12.75):
            right = cv2.remap(texture, xs + 40 + shift, ys, cv2.INTER_CUBIC)
            disp = matcher.disparity(
                np.round(left).astype(np.uint8), np.round(right).astype(np.uint8)
            )
            inner = disp[10:-10, 60:-10]
            assert np.isfinite(inner).mean() > 0.9
            err.append(np.abs(inner[np.isfinite(inner)] - shift))
        errors[iterations] = float(np.median(np.concatenate(err)))
    assert errors[1] < 0.1  # SGBM alone: about 0.2 px
    assert errors[1] < 0.5 * errors[0]
