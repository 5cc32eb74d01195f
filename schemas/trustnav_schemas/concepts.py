"""The paper's perceptual-failure concepts, their weights and the reliability thresholds.

Shared by every teacher (material labels, VLM) and by every consumer of a reliability map, so that
"unreliable" means the same thing in the dataset, the student, the mapping service and the metrics.
"""

from typing import Protocol

import numpy as np

#: Table 1 of the paper: concept name -> weight w_i. M = 1 - max_i w_i * concept_i.
CONCEPT_WEIGHTS: dict[str, float] = {
    "glass": 1.0,
    "flare_overexposure": 1.0,
    "reflective_surface": 1.0,
    "glossy_surface": 1.0,
}

#: Pixels with M <= TAU_HARD become virtual hard obstacles (paper: tau_h = 0.3).
TAU_HARD = 0.3
#: Pixels with TAU_HARD < M <= TAU_SOFT populate the soft layer (paper: tau_s = 0.6).
TAU_SOFT = 0.6


class ReliabilityTeacher(Protocol):
    """Anything that turns an observation into a reliability map M in [0, 1] (low = do not trust).

    ``material`` is the simulator's per-pixel material id image when the teacher can use it (the
    material-label teacher needs it, an image-only VLM teacher ignores it)."""

    name: str

    def reliability(
        self, rgb: np.ndarray, depth: np.ndarray | None = None, material: np.ndarray | None = None
    ) -> np.ndarray:
        """rgb: uint8 (H, W, 3); depth: float32 (H, W) metres, NaN invalid. Returns float32 (H, W)."""
        ...


def combine_concepts(
    scores: dict[str, np.ndarray], weights: dict[str, float] | None = None
) -> np.ndarray:
    """M = 1 - max_i w_i * score_i over the concepts present in ``scores`` (each float (H, W) in [0, 1])."""
    weights = CONCEPT_WEIGHTS if weights is None else weights
    unknown = set(scores) - set(weights)
    if unknown:
        raise ValueError(f"unknown concept(s) {sorted(unknown)}; known: {sorted(weights)}")
    if not scores:
        raise ValueError("combine_concepts needs at least one concept score")
    weighted = [
        weights[name] * np.clip(np.asarray(s, dtype=np.float32), 0.0, 1.0)
        for name, s in scores.items()
    ]
    return (1.0 - np.max(np.stack(weighted), axis=0)).astype(np.float32)


def reliability_patch_tokens(
    reliability: np.ndarray, grid: tuple[int, int], sub: int = 8
) -> np.ndarray:
    """The planner's reliability tokens F_S: M cut into grid[0] x grid[1] patches, each patch
    area-averaged to a sub x sub thumbnail and flattened.

    reliability: float (H, W) in [0, 1] or uint8 (0..255). Returns float32 (grid[0]*grid[1], sub*sub),
    tokens in row-major patch order, so they align with the image feature tokens of the same grid.
    """
    m = np.asarray(reliability)
    if m.ndim != 2:
        raise ValueError(f"reliability map must be 2-D (H, W), got shape {m.shape}")
    if m.dtype == np.uint8:
        m = m.astype(np.float32) / 255.0
    m = np.nan_to_num(m.astype(np.float32), nan=0.0)
    gh, gw = grid
    rows, cols = gh * sub, gw * sub
    # Area resampling by block means after an integer-factor resize keeps this dependency-free.
    ys = (np.arange(rows + 1) * m.shape[0] / rows).astype(int)
    xs = (np.arange(cols + 1) * m.shape[1] / cols).astype(int)
    csum = np.pad(m, ((1, 0), (1, 0))).cumsum(0).cumsum(1)
    area = np.outer(np.diff(ys), np.diff(xs)).astype(np.float32)
    total = (
        csum[ys[1:]][:, xs[1:]]
        - csum[ys[:-1]][:, xs[1:]]
        - csum[ys[1:]][:, xs[:-1]]
        + csum[ys[:-1]][:, xs[:-1]]
    )
    thumb = total / np.maximum(area, 1.0)
    return (
        thumb.reshape(gh, sub, gw, sub)
        .transpose(0, 2, 1, 3)
        .reshape(gh * gw, sub * sub)
        .astype(np.float32)
    )
