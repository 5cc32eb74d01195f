"""Trajectory representations the denoiser works in: ego-path (absolute ego-frame waypoints) and
delta-path (successive displacements), each min-max normalised channel-wise to [-1, 1].

The statistics come from the training set and travel with the checkpoint as JSON, so a planner
denormalises exactly as the network was trained.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import torch

logger = logging.getLogger(__name__)

Representation = Literal["ego", "delta"]
REPRESENTATIONS: tuple[str, ...] = ("ego", "delta")
#: A channel whose training range is narrower than this [m] is widened to it, so that a constant
#: channel (e.g. z in a flat dataset) does not divide by zero and still admits small deviations.
MIN_RANGE_M = 0.1


def positions_to_state(positions: torch.Tensor, representation: Representation) -> torch.Tensor:
    """Ego-frame waypoints (..., H, 3) [m] -> representation state (..., H, 3) [m].

    delta: state_0 = p_0 - origin (= p_0, the ego origin is 0) and state_i = p_i - p_{i-1}, so that
    positions are exactly the cumulative sum of the state."""
    if representation == "ego":
        return positions
    if representation == "delta":
        return torch.diff(positions, dim=-2, prepend=torch.zeros_like(positions[..., :1, :]))
    raise ValueError(f"representation must be one of {REPRESENTATIONS}, got {representation!r}")


def state_to_positions(state: torch.Tensor, representation: Representation) -> torch.Tensor:
    """Inverse of ``positions_to_state``: (..., H, 3) [m] -> ego-frame waypoints (..., H, 3) [m]."""
    if representation == "ego":
        return state
    if representation == "delta":
        return torch.cumsum(state, dim=-2)
    raise ValueError(f"representation must be one of {REPRESENTATIONS}, got {representation!r}")


def positions_grad_to_state_grad(
    grad: torch.Tensor, representation: Representation
) -> torch.Tensor:
    """Map a gradient w.r.t. positions (..., H, 3) to one w.r.t. the state (the transpose of the
    state -> positions Jacobian). For delta-path that is the transpose of the cumsum operator:
    a reversed cumulative sum, dC/d(delta_i) = sum_{k >= i} dC/dp_k."""
    if representation == "ego":
        return grad
    if representation == "delta":
        return torch.flip(torch.cumsum(torch.flip(grad, dims=[-2]), dim=-2), dims=[-2])
    raise ValueError(f"representation must be one of {REPRESENTATIONS}, got {representation!r}")


@dataclass
class Normalizer:
    """Channel-wise min-max normalisation of a representation state to [-1, 1].

    low, high: per-channel (x, y, z) minimum and maximum [m] over the training set."""

    representation: Representation
    low: tuple[float, float, float]
    high: tuple[float, float, float]

    def __post_init__(self) -> None:
        if self.representation not in REPRESENTATIONS:
            raise ValueError(
                f"representation must be one of {REPRESENTATIONS}, got {self.representation!r}"
            )
        self.low = tuple(float(v) for v in self.low)
        self.high = tuple(float(v) for v in self.high)
        if len(self.low) != 3 or len(self.high) != 3:
            raise ValueError(f"low and high need 3 channels each, got {self.low} and {self.high}")
        if not all(np.isfinite(self.low + self.high)):
            raise ValueError(
                f"normaliser bounds must be finite, got low={self.low} high={self.high}"
            )
        if any(h - lo <= 0 for lo, h in zip(self.low, self.high, strict=True)):
            raise ValueError(
                f"normaliser needs high > low on every channel, got low={self.low} high={self.high}"
            )

    @classmethod
    def fit(cls, positions: np.ndarray, representation: Representation) -> Normalizer:
        """Statistics from training trajectories: positions (N, H, 3) ego frame [m]."""
        positions = np.asarray(positions, dtype=np.float64)
        if positions.ndim != 3 or positions.shape[-1] != 3 or positions.shape[0] == 0:
            raise ValueError(f"positions must be (N, H, 3) with N >= 1, got {positions.shape}")
        if not np.isfinite(positions).all():
            raise ValueError("training trajectories contain non-finite values")
        state = positions_to_state(torch.from_numpy(positions), representation).numpy()
        low = state.min(axis=(0, 1))
        high = state.max(axis=(0, 1))
        centre, half = (low + high) / 2, np.maximum((high - low) / 2, MIN_RANGE_M / 2)
        return cls(representation, tuple(centre - half), tuple(centre + half))

    def _bounds(self, like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        low = torch.tensor(self.low, dtype=like.dtype, device=like.device)
        high = torch.tensor(self.high, dtype=like.dtype, device=like.device)
        return low, high

    @property
    def scale(self) -> tuple[float, float, float]:
        """d(normalised)/d(metric) per channel [1/m]."""
        return tuple(2.0 / (h - lo) for lo, h in zip(self.low, self.high, strict=True))

    def normalize(self, state: torch.Tensor) -> torch.Tensor:
        """(..., H, 3) [m] -> (..., H, 3) in [-1, 1] on the training range."""
        low, high = self._bounds(state)
        return 2.0 * (state - low) / (high - low) - 1.0

    def denormalize(self, normalized: torch.Tensor) -> torch.Tensor:
        """Exact inverse of ``normalize``."""
        low, high = self._bounds(normalized)
        return (normalized + 1.0) * 0.5 * (high - low) + low

    def encode(self, positions: torch.Tensor) -> torch.Tensor:
        """Ego-frame waypoints (..., H, 3) [m] -> normalised state."""
        return self.normalize(positions_to_state(positions, self.representation))

    def decode(self, normalized: torch.Tensor) -> torch.Tensor:
        """Normalised state (..., H, 3) -> ego-frame waypoints [m]."""
        return state_to_positions(self.denormalize(normalized), self.representation)

    def to_dict(self) -> dict:
        return {
            "representation": self.representation,
            "low": list(self.low),
            "high": list(self.high),
        }

    @classmethod
    def from_dict(cls, data: dict, source: str = "normalizer") -> Normalizer:
        try:
            return cls(data["representation"], tuple(data["low"]), tuple(data["high"]))
        except KeyError as exc:
            raise ValueError(f"{source}: missing field {exc.args[0]!r}") from exc
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{source}: {exc}") from exc

    def save(self, path: Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=2))

    @classmethod
    def load(cls, path: Path) -> Normalizer:
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(f"cannot read normaliser {path}: {exc}") from exc
        return cls.from_dict(data, source=str(path))
