"""The paper's two reliability stages: virtual hard points, the soft layer, and ray spacing."""

import numpy as np
import pytest
from pydantic import ValidationError

from trustnav_mapping.config import MappingConfig
from trustnav_mapping.observation import (
    fit_plane,
    observe,
    ray_strides,
    reading_ends,
    unreliable_regions,
    virtual_depth_ranges,
    virtual_start_depths,
)
from trustnav_mapping.synthetic import intrinsics_for, look_at


def test_virtual_depths_run_near_to_far_no_wider_than_a_voxel():
    config = MappingConfig(near_m=0.3, far_m=5.0, resolution_m=0.1)
    depths = config.virtual_depths()
    assert depths[0] == pytest.approx(0.3) and depths[-1] == pytest.approx(5.0)
    assert np.diff(depths).max() <= 0.1 + 1e-6
    finer = MappingConfig(virtual_step_m=0.04).virtual_depths()
    assert np.diff(finer).max() <= 0.04 + 1e-6
    with pytest.raises(ValidationError, match="virtual_step_m"):
        MappingConfig(virtual_step_m=0.2)


def test_ray_strides_keep_neighbouring_samples_under_a_voxel_apart():
    config = MappingConfig()
    focal = intrinsics_for(640, 480)[0]
    depths = config.virtual_depths()
    base = config.stride_for(focal, focal)
    assert base * config.far_m / focal < config.resolution_m
    strides = ray_strides(config, depths, focal, base)
    lateral = base * strides * depths / focal
    assert np.all(lateral < config.resolution_m)
    assert strides[0] > strides[-1] == 1  # near the camera far fewer rays are needed


def test_two_stages_split_pixels_by_thresholds():
    config = MappingConfig()
    w, h = 64, 48
    K = intrinsics_for(w, h)
    depth = np.full((h, w), 2.0, dtype=np.float32)
    m = np.ones((h, w), dtype=np.float32)
    m[:, :16] = 0.3  # hard: M <= tau_h (boundary included)
    m[:, 16:32] = 0.6  # soft: tau_h < M <= tau_s (boundary included)
    obs = observe(config, depth, K, np.eye(4), m)
    assert obs.pixel_counts == {
        "hard": 16 * h,
        "soft": 16 * h,
        "reliable": 32 * h,
        "invalid_depth": 0,
    }
    # Virtual points lie on the rays of their pixels (x < 0 for the left columns) at every depth
    # from near_m (the regions touch the image edge) to just past their pixels' reading (2 m).
    end = 2.0 + config.plane_tolerance_m + 4 * config.plane_tolerance_per_m2
    end += config.plane_thickness_m
    for cloud in (obs.virtual_hard, obs.virtual_soft):
        assert len(cloud) > 0
        assert cloud[:, 2].min() == pytest.approx(config.near_m)
        assert 2.0 <= cloud[:, 2].max() <= end
        assert np.all(cloud[:, 0] < 0)
        assert np.all(np.diff(np.unique(cloud[:, 2])) <= config.resolution_m + 1e-5)
    assert obs.virtual_hard[:, 0].max() < obs.virtual_soft[:, 0].max()
    # Only reliable pixels carve, and never past surface_margin_m short of the surface.
    assert np.all(obs.free_points[:, 0] > -1e-6)
    assert obs.free_points[:, 2].max() <= 2.0 - config.surface_margin_m + 1e-6
    # Depth points come from every valid pixel, reliable or not.
    assert obs.depth_points[:, 0].min() < 0 < obs.depth_points[:, 0].max()


def test_uint8_reliability_and_wrong_shapes():
    config = MappingConfig()
    K = intrinsics_for(32, 24)
    depth = np.full((24, 32), 2.0, dtype=np.float32)
    obs = observe(config, depth, K, np.eye(4), np.zeros((24, 32), dtype=np.uint8))
    assert obs.pixel_counts["hard"] == 24 * 32 and len(obs.free_points) == 0
    with pytest.raises(ValueError, match="reliability map has shape"):
        observe(config, depth, K, np.eye(4), np.zeros((12, 16), dtype=np.uint8))
    with pytest.raises(ValueError, match="within"):
        observe(config, depth, K, np.eye(4), np.full((24, 32), 1.5, dtype=np.float32))
    with pytest.raises(ValueError, match="float metres"):
        observe(config, depth.astype(np.uint16), K, np.eye(4))


@pytest.mark.parametrize(("width", "height"), [(320, 240), (640, 480)])  # base grid 1 and 3
def test_virtual_points_project_back_onto_their_pixels_at_the_virtual_depths(width, height):
    config = MappingConfig()
    K = intrinsics_for(width, height)
    eye = np.array([1.0, -2.0, 1.5])
    T = look_at(eye, eye + np.array([np.cos(0.7), np.sin(0.7), -0.2]))  # turned, tilted, moved
    depth = np.full((height, width), 3.0, dtype=np.float32)
    m = np.ones((height, width), dtype=np.float32)
    m[height // 4 : height // 2, width // 5 : width // 2] = 0.1  # hard block
    m[height // 2 :, width // 2 :] = 0.5  # soft block
    obs = observe(config, depth, K, T, m)
    fx, fy, cx, cy = K
    for cloud, low, high in ((obs.virtual_hard, 0.0, 0.3), (obs.virtual_soft, 0.3, 0.6)):
        assert len(cloud) > 0
        cam = (cloud - T[:3, 3]) @ T[:3, :3]
        z = cam[:, 2]
        depths = config.virtual_depths()
        assert np.abs(z[:, None] - depths[None, :]).min(axis=1).max() < 1e-4
        u = fx * cam[:, 0] / z + cx
        v = fy * cam[:, 1] / z + cy
        assert np.abs(u - np.rint(u)).max() < 1e-2 and np.abs(v - np.rint(v)).max() < 1e-2
        values = m[np.rint(v).astype(int), np.rint(u).astype(int)]
        assert np.all((values > low) & (values <= high))
    # Free space: only on reliable rays, never deeper than the surface less the margin.
    cam = (obs.free_points - T[:3, 3]) @ T[:3, :3]
    assert cam[:, 2].max() <= 3.0 - config.surface_margin_m + 1e-4
    u = np.rint(fx * cam[:, 0] / cam[:, 2] + cx).astype(int)
    v = np.rint(fy * cam[:, 1] / cam[:, 2] + cy).astype(int)
    assert np.all(m[v, u] > config.tau_soft)


def _window_scene(w: int = 64, h: int = 48, wall_m: float = 3.0):
    """A wall at wall_m with an unreliable window in its middle (not touching the image edge)."""
    depth = np.full((h, w), wall_m, dtype=np.float32)
    m = np.ones((h, w), dtype=np.float32)
    m[16:32, 20:44] = 0.0
    depth[16:32, 20:44] = 9.0  # the sensor reads through the glass
    return depth, m


def test_virtual_points_begin_before_the_surface_around_their_region():
    depth, m = _window_scene()
    unreliable = m <= 0.6
    start = virtual_start_depths(depth, unreliable, ~unreliable, 0.3, 0.5, 2)
    assert np.allclose(start[16:32, 20:44], 2.5)  # the wall at 3 m less the margin
    assert np.allclose(start[~unreliable], 0.3)
    obs = observe(
        MappingConfig(virtual_start="border"), depth, intrinsics_for(64, 48), np.eye(4), m
    )
    assert obs.virtual_hard[:, 2].min() >= 2.5 - 1e-5
    assert obs.virtual_hard[:, 2].max() == pytest.approx(5.0)  # to far_m
    paper = observe(
        MappingConfig(virtual_start="near"), depth, intrinsics_for(64, 48), np.eye(4), m
    )
    assert paper.virtual_hard[:, 2].min() == pytest.approx(0.3)


@pytest.mark.parametrize("virtual_start", ["border", "plane"])
def test_virtual_points_end_just_past_the_reading_where_no_slab_bounds_them(virtual_start):
    depth, m = _window_scene()
    depth[:24] = 3.5  # the wall above the window steps back: its ring is not one plane
    depth[16:32, 20:44] = 4.0  # through the pane the sensor reads a wall behind it
    depth[16:24, 20:44] = np.nan  # and nothing in the pane's upper half
    config = MappingConfig(virtual_start=virtual_start)
    K = intrinsics_for(64, 48)
    obs = observe(config, depth, K, np.eye(4), m)
    _, v = _pixels(obs.virtual_hard, K, np.eye(4))
    z = obs.virtual_hard[:, 2]
    end = 4.0 + config.plane_tolerance_m + 16 * config.plane_tolerance_per_m2
    end += config.plane_thickness_m
    lower = v >= 24
    assert 4.0 <= z[lower].max() <= end + 1e-5  # the pane (3 to 3.5 m) lies well inside
    assert z[lower].min() == pytest.approx(3.0 - config.virtual_margin_m)
    assert z[~lower].max() == pytest.approx(config.far_m)  # no reading: no bound
    assert obs.hard_guess.all()
    far = observe(config.model_copy(update={"virtual_end": "far"}), depth, K, np.eye(4), m)
    assert far.virtual_hard[:, 2].max() == pytest.approx(config.far_m)
    assert len(far.virtual_hard) > len(obs.virtual_hard)


def test_each_column_reads_its_own_border_of_an_oblique_wall():
    h, w = 48, 64
    # A wall whose depth grows from 2 m (left) to 5 m (right), a mirror across the middle.
    depth = np.broadcast_to(np.linspace(2.0, 5.0, w, dtype=np.float32), (h, w)).copy()
    unreliable = np.zeros((h, w), dtype=bool)
    unreliable[10:30, 10:50] = True
    start = virtual_start_depths(depth, unreliable, ~unreliable, 0.3, 0.5, 2)
    inside = start[20, 10:50]
    assert np.allclose(inside, depth[20, 10:50] - 0.5, atol=1e-5)  # wall above and below
    assert np.all(np.diff(inside) > 0)


def test_regions_touching_the_image_edge_or_without_a_trusted_ring_keep_the_whole_ray():
    depth, m = _window_scene()
    unreliable = m <= 0.6
    unreliable[:, :4] = True  # a second region along the left edge
    trusted = ~unreliable
    start = virtual_start_depths(depth, unreliable, trusted, 0.3, 0.5, 2)
    assert np.allclose(start[:, :4], 0.3)
    assert np.allclose(start[16:32, 20:44], 2.5)
    # The window's ring made of invalid depth: nothing says where its surface is.
    trusted[12:36, 16:48] = False
    start = virtual_start_depths(depth, unreliable, trusted, 0.3, 0.5, 2)
    assert np.allclose(start[16:32, 20:44], 0.3)
    # A near surface never starts the points before near_m.
    start = virtual_start_depths(np.full_like(depth, 0.5), m <= 0.6, m > 0.6, 0.3, 0.5, 2)
    assert np.allclose(start, 0.3)


def test_a_region_cut_by_the_image_edge_is_trusted_only_where_it_stands_on_seen_ground():
    h, w = 48, 64
    depth = np.full((h, w), 3.0, dtype=np.float32)
    unreliable = np.zeros((h, w), dtype=bool)
    unreliable[5:30, :] = True  # a glass wall across the whole view, the floor seen below it
    start = virtual_start_depths(depth, unreliable, ~unreliable, 0.3, 0.5, 2)
    assert np.allclose(start[5:30], 2.5)
    cut = np.zeros((h, w), dtype=bool)
    cut[20:, 10:40] = True  # a pane whose foot lies below the view: its border may be far behind
    start = virtual_start_depths(depth, cut, ~cut, 0.3, 0.5, 2)
    assert np.allclose(start[20:, 10:40], 0.3)


def test_a_region_in_a_plane_becomes_a_slab_about_that_plane():
    depth, m = _window_scene()
    config = MappingConfig()
    assert config.virtual_start == "plane"
    obs = observe(config, depth, intrinsics_for(64, 48), np.eye(4), m)
    # The wall at z = 3 holds the window: the slab runs 0.3 m in front of it to 0.3 m behind it.
    z = obs.virtual_hard[:, 2]
    assert z.min() >= 3.0 - config.plane_margin_m - 1e-4
    assert z.max() <= 3.0 + config.plane_thickness_m + 1e-4
    assert len(z) and not obs.hard_guess.any()  # placed by the slab, no guess


def _floor_view(w: int = 64, h: int = 48):
    """A camera 1.2 m above a floor, pitched 40 degrees down; a glossy patch in the middle."""
    K = intrinsics_for(w, h)
    pitch = np.radians(40.0)
    # camera optical frame: z forward and down, y down; the floor normal in it
    normal = np.array([0.0, -np.cos(pitch), -np.sin(pitch)])  # points up, to the camera
    fx, fy, cx, cy = K
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    rays = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u, dtype=float)], axis=-1)
    along = rays @ normal  # < 0 where the ray descends to the floor
    depth = np.where(along < 0, -1.2 / np.minimum(along, -1e-9), np.nan).astype(np.float32)
    m = np.ones((h, w), dtype=np.float32)
    m[20:34, 16:48] = 0.0
    return depth, m, K, normal


@pytest.mark.parametrize("cell_px", [1, 2])
def test_a_glossy_floor_patch_stays_on_the_floor(cell_px):
    depth, m, K, normal = _floor_view()
    config = MappingConfig(region_cell_px=cell_px)  # 2: each pixel's slab along its own ray
    obs = observe(config, depth, K, np.eye(4), m)
    height = obs.virtual_hard.astype(np.float64) @ normal + 1.2  # above the floor [m]
    assert len(height) and height.max() <= config.plane_margin_m + 0.02
    assert height.min() >= -config.plane_thickness_m - 0.02
    # The border rule walls off the air above the patch along its rays.
    border = observe(MappingConfig(virtual_start="border"), depth, K, np.eye(4), m)
    assert (border.virtual_hard.astype(np.float64) @ normal + 1.2).max() > 0.5


def test_fit_plane_refuses_lines_and_corners():
    rng = np.random.default_rng(0)
    tolerance = np.full(400, 0.03)
    flat = np.c_[rng.uniform(-1, 1, (400, 2)), np.full(400, 3.0)] + rng.normal(0, 0.005, (400, 3))
    normal, offset = fit_plane(flat, tolerance, 0.85, 0.1)
    assert abs(normal[2]) == pytest.approx(1.0, abs=1e-2) and offset == pytest.approx(
        -3.0, abs=0.02
    )
    line = np.c_[rng.uniform(-1, 1, 400), np.full(400, 0.5), np.full(400, 3.0)]
    assert fit_plane(line, tolerance, 0.85, 0.1) is None  # the foot of a pane fixes no plane
    corner = flat.copy()
    corner[200:, 2] = 3.0 + corner[200:, 0] + 1.0  # half on a second, inclined plane
    assert fit_plane(corner, tolerance, 0.85, 0.1) is None
    assert fit_plane(flat[:5], tolerance[:5], 0.85, 0.1) is None


def test_regions_are_numbered_in_raster_order_with_their_rings():
    from scipy import ndimage

    rng = np.random.default_rng(3)
    for k in range(6):
        # Many small regions close together: where two lie within the border of a pixel, the
        # ring takes the higher number, so the numbering must be scipy's raster order exactly.
        seeds = rng.random((60, 80)) < 0.01 + 0.01 * (k % 3)
        unreliable = ndimage.binary_dilation(seeds) if k % 2 else seeds
        trusted = ~unreliable & (rng.random((60, 80)) < 0.9)
        regions = unreliable_regions(unreliable, trusted, border_px=3)
        labels, count = ndimage.label(unreliable, structure=np.ones((3, 3), dtype=bool))
        around = ndimage.maximum_filter(labels, size=7, mode="constant")
        assert regions.count == count > 1
        assert np.array_equal(regions.labels, labels)
        assert np.array_equal(regions.around, around)
        assert np.array_equal(regions.ring, trusted & (labels == 0) & (around > 0))
        rows, cols, region = regions.ring_pixels
        assert np.array_equal(region, around[rows, cols]) and regions.ring[rows, cols].all()
    empty = unreliable_regions(np.zeros((5, 5), bool), np.ones((5, 5), bool), 3)
    assert empty.count == 0 and not empty.ring.any() and len(empty.inside) == 0


def test_regions_whose_ring_is_not_one_plane_keep_the_border_rule():
    depth, m = _window_scene()
    depth[:24] = 4.0  # the wall above the window steps back: its ring spans two planes
    unreliable = m <= 0.6
    trusted = ~unreliable
    config = MappingConfig()
    start, end, slab = virtual_depth_ranges(
        config, depth, intrinsics_for(64, 48), 1, unreliable, trusted
    )
    border = virtual_start_depths(depth, unreliable, trusted, 0.3, 0.5, 3)
    np.testing.assert_allclose(start[unreliable], border[unreliable])
    np.testing.assert_allclose(end[unreliable], reading_ends(config, depth)[unreliable])
    assert not slab[unreliable].any()  # guesses


def _glossy_floor_view(w: int = 64, h: int = 48):
    """A camera 1.2 m above the floor looking 2 m ahead and down; its lower half sees the floor.
    A glossy strip across the bottom of the view reads reflections, 0.5 m below the floor; it
    joins a mirror on the left (reading the far wall), so its ring spans two planes."""
    K = intrinsics_for(w, h)
    T = look_at(np.array([0.0, 0.0, 1.2]), np.array([2.0, 0.0, 0.6]))
    fx, fy, cx, cy = K
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    rays = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones((h, w))], axis=-1)
    drop = -(rays @ T[2, :3])  # metres of height lost per metre of z-depth
    with np.errstate(divide="ignore", invalid="ignore"):
        floor = np.where(drop > 1e-3, 1.2 / drop, np.nan)
        reflection = np.where(drop > 1e-3, 1.7 / drop, np.nan)  # 0.5 m below the floor
    depth = np.where(np.isfinite(floor), floor, 4.0).astype(np.float32)  # a wall above
    m = np.ones((h, w), dtype=np.float32)
    patch = v >= 30
    mirror = (u < 6) & ~patch
    m[patch] = 0.0
    depth[patch] = reflection[patch]
    m[mirror] = 0.0
    depth[mirror] = 6.0
    return depth, m, K, T, patch, u


def _pixels(points: np.ndarray, K, T) -> tuple[np.ndarray, np.ndarray]:
    """(u, v) pixel of each world point."""
    cam = (points - T[:3, 3]) @ T[:3, :3]
    return (
        np.rint(K[0] * cam[:, 0] / cam[:, 2] + K[2]),
        np.rint(K[1] * cam[:, 1] / cam[:, 2] + K[3]),
    )


def test_a_glossy_floor_under_the_camera_becomes_a_floor_slab():
    depth, m, K, T, _, _ = _glossy_floor_view()
    config = MappingConfig()

    def strip_heights(cfg: MappingConfig) -> np.ndarray:
        points = observe(cfg, depth, K, T, m).virtual_hard
        u, v = _pixels(points, K, T)
        return points[(u >= 8) & (v >= 30), 2]

    z = strip_heights(config)
    assert len(z) and z.max() <= config.plane_margin_m + 1e-3  # no wedge over the air
    assert z.min() >= -config.plane_thickness_m - 1e-3
    # Without the floor rule (or with the paper's) the strip walls off the air before the camera.
    for other in (MappingConfig(floor_z_m=None), MappingConfig(virtual_start="near")):
        assert strip_heights(other).max() > 0.8


def test_a_pane_standing_on_a_glossy_floor_keeps_its_wedge():
    depth, m, K, T, patch, u = _glossy_floor_view()
    pane = (u >= 28) & (u < 36)
    m[pane] = 0.0  # the pane rises from the strip; through it the sensor reads the far wall
    depth[pane & ~patch] = 6.0
    config = MappingConfig()
    points = observe(config, depth, K, T, m).virtual_hard
    column, row = _pixels(points, K, T)
    strip = row >= 30
    # Below the pane's visible part the reflections may be seen through it: no floor slab there.
    in_pane = strip & (column >= 28) & (column < 36)
    assert points[in_pane, 2].max() > 0.8
    beside = strip & (((column >= 8) & (column < 26)) | (column >= 38))
    assert points[beside, 2].max() <= config.plane_margin_m + 1e-3


def test_a_one_pixel_region_keeps_its_surface_on_the_region_grid():
    # A 1-pixel-wide unreliable column (a pane's edge, a glare streak) on a wall 2 m away, at 64x48
    # with the region rules on two-pixel cells: an even column is not a cell's depth pixel, and
    # it must still be a region held by the wall, not a ray from near_m.
    depth = np.full((48, 64), 2.0, dtype=np.float32)
    for column in (30, 31):
        unreliable = np.zeros(depth.shape, dtype=bool)
        unreliable[10:30, column] = True
        config = MappingConfig(virtual_start="border", region_cell_px=2)
        start, _, _ = virtual_depth_ranges(
            config, depth, intrinsics_for(64, 48), 1, unreliable, ~unreliable
        )
        assert np.allclose(start[unreliable], 2.0 - config.virtual_margin_m)
