"""Ego-path and delta-path representations and their normalisation."""

import numpy as np
import pytest
import torch

from trustnav_planner.representation import (
    Normalizer,
    positions_grad_to_state_grad,
    positions_to_state,
    state_to_positions,
)


def _trajectories(n: int = 6, h: int = 12) -> np.ndarray:
    rng = np.random.default_rng(0)
    steps = rng.normal([0.3, 0.0, 0.0], [0.05, 0.1, 0.02], size=(n, h, 3))
    return np.cumsum(steps, axis=1)


@pytest.mark.parametrize("representation", ["ego", "delta"])
def test_round_trip(representation: str, tmp_path) -> None:
    traj = _trajectories()
    norm = Normalizer.fit(traj, representation)
    encoded = norm.encode(torch.from_numpy(traj))
    assert encoded.min() >= -1 - 1e-9 and encoded.max() <= 1 + 1e-9
    assert torch.allclose(norm.decode(encoded), torch.from_numpy(traj), atol=1e-9)
    norm.save(tmp_path / "n.json")
    again = Normalizer.load(tmp_path / "n.json")
    assert again == norm


def test_delta_is_successive_displacement_and_cumsum_inverts() -> None:
    p = torch.tensor([[1.0, 0, 0], [1.5, 0.5, 0], [3.0, 0.5, 1.0]])
    d = positions_to_state(p, "delta")
    assert torch.allclose(d, torch.tensor([[1.0, 0, 0], [0.5, 0.5, 0], [1.5, 0, 1.0]]))
    assert torch.allclose(state_to_positions(d, "delta"), p)


def test_delta_gradient_is_transpose_of_cumsum() -> None:
    delta = torch.randn(8, 3, dtype=torch.float64, requires_grad=True)
    weights = torch.randn(8, 3, dtype=torch.float64)
    (state_to_positions(delta, "delta") * weights).sum().backward()
    assert torch.allclose(positions_grad_to_state_grad(weights, "delta"), delta.grad)


def test_constant_channel_and_bad_input() -> None:
    traj = _trajectories()
    traj[..., 2] = 0.0
    norm = Normalizer.fit(traj, "ego")
    assert norm.high[2] - norm.low[2] == pytest.approx(0.1)
    with pytest.raises(ValueError, match="non-finite"):
        Normalizer.fit(np.full((2, 4, 3), np.nan), "ego")
    with pytest.raises(ValueError, match="representation"):
        Normalizer("polar", (0, 0, 0), (1, 1, 1))
