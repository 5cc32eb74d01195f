"""CHOMP potential, the trilinear ESDF lookup and the cost terms."""

import math

import numpy as np
import pytest
import torch

from trustnav_planner.costs import (
    CostConfig,
    EgoFrame,
    EsdfGrid,
    chomp_potential,
    project_reliability,
    sanitize_layer,
    trajectory_costs,
    unreliability_cost,
)


def test_chomp_three_branches_and_continuity() -> None:
    eps = 0.4
    d = torch.tensor([-0.5, -0.1, 0.0, 0.1, 0.4, 0.7], dtype=torch.float64)
    expected = [0.5 + 0.2, 0.1 + 0.2, 0.2, (0.1 - 0.4) ** 2 / 0.8, 0.0, 0.0]
    assert torch.allclose(chomp_potential(d, eps), torch.tensor(expected, dtype=torch.float64))
    for at in (0.0, eps):
        x = torch.tensor([at - 1e-7, at + 1e-7], dtype=torch.float64, requires_grad=True)
        c = chomp_potential(x, eps)
        c.sum().backward()
        assert abs(float((c[0] - c[1]).detach())) < 1e-6  # value continuous
        assert abs(float(x.grad[0] - x.grad[1])) < 1e-5  # slope continuous
    x = torch.tensor([0.0], dtype=torch.float64, requires_grad=True)
    chomp_potential(x + 1e-9, eps).backward()
    assert float(x.grad) == pytest.approx(-1.0, abs=1e-6)


def _linear_field(
    shape=(6, 5, 4), res=0.5, origin=(1.0, -2.0, 0.5)
) -> tuple[np.ndarray, tuple, float]:
    ix, iy, iz = np.meshgrid(*[np.arange(n) for n in shape], indexing="ij")
    x = origin[0] + ix * res
    y = origin[1] + iy * res
    z = origin[2] + iz * res
    return (0.3 * x - 0.7 * y + 1.1 * z).astype(np.float32), origin, res


def test_lookup_hits_voxel_centres_and_interpolates_linearly() -> None:
    field, origin, res = _linear_field()
    grid = EsdfGrid(field, origin, res)
    centre = torch.tensor([[origin[0] + 2 * res, origin[1] + 3 * res, origin[2] + 1 * res]])
    assert float(grid.lookup(centre)) == pytest.approx(float(field[2, 3, 1]), abs=1e-5)
    inner = torch.tensor([[2.13, -1.27, 1.31]], dtype=torch.float64)
    expected = 0.3 * 2.13 - 0.7 * -1.27 + 1.1 * 1.31
    assert float(grid.lookup(inner)) == pytest.approx(expected, abs=1e-5)


def test_lookup_gradient_matches_finite_differences() -> None:
    rng = np.random.default_rng(1)
    field = rng.normal(size=(7, 6, 5)).astype(np.float32)
    grid = EsdfGrid(field, (0.0, 0.0, 0.0), 0.25)
    p = torch.tensor(
        [[0.61, 0.37, 0.52], [1.02, 0.88, 0.33]], dtype=torch.float64, requires_grad=True
    )
    grid.lookup(p).sum().backward()
    h = 1e-5
    for i in range(2):
        for a in range(3):
            step = torch.zeros_like(p)
            step[i, a] = h
            fd = (grid.lookup(p.detach() + step)[i] - grid.lookup(p.detach() - step)[i]) / (2 * h)
            assert float(p.grad[i, a]) == pytest.approx(float(fd), rel=1e-4, abs=1e-6)


def test_outside_map_is_free_and_flat() -> None:
    field = np.full((4, 4, 4), -0.2, dtype=np.float32)
    field[0, 0, 0] = 1.5
    grid = EsdfGrid(field, (0.0, 0.0, 0.0), 0.5)
    far = torch.tensor([[10.0, 10.0, 10.0]], requires_grad=True)
    value = grid.lookup(far)
    value.sum().backward()
    assert float(value.detach()) == pytest.approx(1.5)
    assert torch.all(far.grad == 0)
    assert grid.outside_fraction(far) == 1.0


def test_bounds_are_obstacles_inside_the_grid_and_beyond_it() -> None:
    # A free 2 m grid over z in [0, 2] in a room 3 m tall: the ceiling lies above the grid.
    field = np.full((5, 5, 5), 2.0, dtype=np.float32)
    grid = EsdfGrid(field, (0.0, 0.0, 0.0), 0.5, bounds=((-1.0, -1.0, 0.0), (5.0, 5.0, 3.0)))
    p = torch.tensor(
        [[1.0, 1.0, 1.0], [1.0, 1.0, 0.2], [1.0, 1.0, 2.8], [1.0, 1.0, 3.5]], requires_grad=True
    )
    value = grid.lookup(p)
    value.sum().backward()
    assert value.detach().tolist() == pytest.approx([1.0, 0.2, 0.2, -0.5], abs=1e-6)
    # above the grid the ceiling still repels, and beyond the room it pulls back in
    assert p.grad[2].tolist() == pytest.approx([0.0, 0.0, -1.0])
    assert p.grad[3].tolist() == pytest.approx([0.0, 0.0, -1.0])
    assert grid.outside_fraction(p[2:]) == 1.0
    # at the voxel centres, the layer with the faces joined is what the lookup reads
    centre = torch.tensor([[1.0, 1.5, 0.0], [2.0, 2.0, 2.0]])
    np.testing.assert_allclose(
        grid.bounded_distance()[[2, 4], [3, 4], [0, 4]], grid.lookup(centre).numpy(), atol=1e-6
    )
    assert grid.bounded_distance()[:, :, 0].max() == 0.0  # the floor
    unbounded = EsdfGrid(field, (0.0, 0.0, 0.0), 0.5)
    assert float(unbounded.lookup(p[2:3].detach())) == pytest.approx(2.0)
    with pytest.raises(ValueError, match="bounds"):
        EsdfGrid(field, (0.0, 0.0, 0.0), 0.5, bounds=((0.0, 0.0, 0.0), (1.0, 0.0, 1.0)))


def test_nan_is_refused_or_made_occupied() -> None:
    field = np.ones((3, 3, 3), dtype=np.float32)
    field[1, 1, 1] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        EsdfGrid(field, (0, 0, 0), 0.1)
    clean, n_bad = sanitize_layer(field, 0.1)
    assert n_bad == 1 and clean[1, 1, 1] == pytest.approx(-0.1)


def test_ego_frame_round_trip_and_costs() -> None:
    frame = EgoFrame((1.0, 2.0, 1.5), math.pi / 2)
    p = torch.tensor([[1.0, 0.0, 0.0]], dtype=torch.float64)
    world = frame.to_world(p)
    assert torch.allclose(world, torch.tensor([[1.0, 3.0, 1.5]], dtype=torch.float64))
    assert torch.allclose(frame.to_ego(world), p)
    # A wall at world y >= 4: distance = 4 - y.
    shape = (10, 12, 4)
    ys = np.arange(shape[1]) * 0.5
    hard = np.broadcast_to((4.0 - ys)[None, :, None], shape).astype(np.float32)
    grid = EsdfGrid(hard, (0.0, 0.0, 0.0), 0.5)
    cfg = CostConfig()
    # Two candidates straight ahead (world +y): one stops short of the wall, one enters it.
    short = torch.stack([torch.tensor([0.1 * i, 0.0, 0.0]) for i in range(10)])
    deep = torch.stack([torch.tensor([0.3 * i, 0.0, 0.0]) for i in range(10)])
    terms = trajectory_costs(
        torch.stack([short, deep]), torch.tensor([0.9, 0.0, 0.0]), frame, cfg, hard=grid
    )
    assert float(terms.obs[0]) == 0.0
    assert float(terms.obs[1]) > 0.0
    assert float(terms.goal[0]) == pytest.approx(0.0, abs=1e-6)
    assert torch.allclose(terms.total, cfg.w_obs * terms.obs + cfg.w_goal * terms.goal)
    with pytest.raises(ValueError, match="perc_epsilon_m"):
        CostConfig(obs_epsilon_m=1.0, perc_epsilon_m=0.5)


def test_unreliability_cost_is_the_mean_doubt_over_waypoints_in_view() -> None:
    from .helpers import camera_pose

    camera = camera_pose(position=(0.0, 0.0, 1.5), yaw=0.0).matrix()
    k = (4.0, 4.0, 3.5, 2.5)  # 8x6 px, 90 degrees across
    m = np.ones((6, 8))
    m[:, :4] = 0.25  # the left half of the image: the vehicle's left (+y)
    ahead = np.linspace(0.5, 3.0, 6)
    left = np.stack([ahead, 0.4 * ahead, np.full(6, 1.5)], axis=-1)
    right = left * np.array([1.0, -1.0, 1.0])
    behind = left * np.array([-1.0, 1.0, 1.0])
    half = np.concatenate([left[:3], right[3:]])
    tau = project_reliability(np.stack([left, behind]), m, k, camera)
    assert tau.shape == (2, 6) and np.allclose(tau[0], 0.25) and np.isnan(tau[1]).all()
    cost = unreliability_cost(np.stack([left, right, behind, half]), m, k, camera)
    np.testing.assert_allclose(cost, [0.75, 0.0, 0.0, 0.375])
    # Out of view to the left, in front of the camera: the left border's doubt, not none.
    aside = np.stack([ahead, 3.0 * ahead, np.full(6, 1.5)], axis=-1)
    assert np.isnan(project_reliability(aside, m, k, camera)).all()
    np.testing.assert_allclose(unreliability_cost(aside[None], m, k, camera), [0.75])
