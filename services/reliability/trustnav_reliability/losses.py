"""The paper's distillation objective: cosine feature imitation, hard-negative L1 and SSIM.

L = w_feat L_feat + w_task [(1 - w_ssim) L_task + w_ssim L_SSIM]  (paper, "Training objective").
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

logger = logging.getLogger(__name__)

# SSIM constants of Wang et al. (2004) for data range 1: Gaussian window sigma 1.5, 11 taps.
_SSIM_SIGMA = 1.5
_SSIM_RADIUS = 5
_SSIM_C1 = 0.01**2
_SSIM_C2 = 0.03**2


@dataclass(frozen=True)
class LossConfig:
    """Weights of the distillation objective. w_max = 4 is the paper's; the others it leaves open."""

    w_feat: float = 0.5
    w_task: float = 1.0
    w_ssim: float = 0.2
    w_max: float = 4.0

    def __post_init__(self) -> None:
        if self.w_feat < 0 or self.w_task <= 0 or self.w_max < 0:
            raise ValueError(
                f"need w_feat >= 0, w_task > 0, w_max >= 0; got {self.w_feat}, {self.w_task}, {self.w_max}"
            )
        if not 0.0 <= self.w_ssim <= 1.0:
            raise ValueError(f"w_ssim must be in [0, 1], got {self.w_ssim}")


@dataclass
class LossTerms:
    """The total and each term (scalars); ``feat`` is None when no feature teacher is used."""

    total: torch.Tensor
    task: torch.Tensor
    ssim: torch.Tensor
    feat: torch.Tensor | None

    def as_floats(self) -> dict[str, float]:
        out = {
            "loss": float(self.total.detach()),
            "task": float(self.task.detach()),
            "ssim": float(self.ssim.detach()),
        }
        if self.feat is not None:
            out["feat"] = float(self.feat.detach())
        return out


def hard_negative_l1(student: torch.Tensor, teacher: torch.Tensor, w_max: float) -> torch.Tensor:
    """L_task = sum_i w_i |M_S,i - M_T,i| / sum_i w_i with w_i = 1 + w_max (1 - M_T,i).

    student, teacher: (B, 1, H, W) in [0, 1]; sums run over every pixel of the batch."""
    weights = 1.0 + w_max * (1.0 - teacher)
    return (weights * (student - teacher).abs()).sum() / weights.sum()


def _gaussian_window(device: torch.device, dtype: torch.dtype) -> torch.Tensor:
    x = torch.arange(-_SSIM_RADIUS, _SSIM_RADIUS + 1, device=device, dtype=dtype)
    g = torch.exp(-(x**2) / (2 * _SSIM_SIGMA**2))
    g = g / g.sum()
    return (g[:, None] * g[None, :])[None, None]


def ssim(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Mean SSIM of two (B, 1, H, W) maps in [0, 1] over the window positions that fit inside the
    image (the same as skimage's structural_similarity with gaussian_weights=True, sigma=1.5,
    use_sample_covariance=False, data_range=1). Needs H, W >= 11."""
    if min(a.shape[-2:]) < 2 * _SSIM_RADIUS + 1:
        raise ValueError(f"SSIM needs maps of at least 11x11 px, got {tuple(a.shape[-2:])}")
    window = _gaussian_window(a.device, a.dtype)

    def blur(x: torch.Tensor) -> torch.Tensor:
        return F.conv2d(x, window)

    mu_a, mu_b = blur(a), blur(b)
    var_a = blur(a * a) - mu_a**2
    var_b = blur(b * b) - mu_b**2
    cov = blur(a * b) - mu_a * mu_b
    num = (2 * mu_a * mu_b + _SSIM_C1) * (2 * cov + _SSIM_C2)
    den = (mu_a**2 + mu_b**2 + _SSIM_C1) * (var_a + var_b + _SSIM_C2)
    return (num / den).mean()


class FeatureAdapters(nn.Module):
    """Per-level 1x1 convolutions lifting the student's stage widths to the teacher's width."""

    def __init__(self, student_dims: tuple[int, ...], teacher_dim: int) -> None:
        super().__init__()
        self.adapters = nn.ModuleList(
            nn.Conv2d(c, teacher_dim, kernel_size=1) for c in student_dims
        )

    def forward(self, features: tuple[torch.Tensor, ...]) -> list[torch.Tensor]:
        return [adapter(f) for adapter, f in zip(self.adapters, features, strict=True)]


def feature_imitation(
    student: list[torch.Tensor] | tuple[torch.Tensor, ...], teacher: list[torch.Tensor]
) -> torch.Tensor:
    """L_feat = mean over levels s of E[1 - cos(F_S^(s), F_T^(s))], cosine over channels.

    student[s]: adapted features (B, C_T, h_s, w_s); teacher[s]: (B, C_T, h'_s, w'_s). The teacher
    map is resampled bilinearly to the student level's grid, so a single-scale ViT supervises the
    student's pyramid (what ViT-Adapter's multi-scale outputs provide)."""
    if len(student) != len(teacher):
        raise ValueError(f"{len(student)} student levels but {len(teacher)} teacher levels")
    terms = []
    for s, t in zip(student, teacher, strict=True):
        if s.shape[1] != t.shape[1]:
            raise ValueError(f"adapted student width {s.shape[1]} != teacher width {t.shape[1]}")
        t = F.interpolate(t.to(s.dtype), size=s.shape[-2:], mode="bilinear", align_corners=False)
        terms.append((1.0 - F.cosine_similarity(s, t, dim=1, eps=1e-8)).mean())
    return torch.stack(terms).mean()


def distillation_loss(
    student_map: torch.Tensor,
    teacher_map: torch.Tensor,
    config: LossConfig,
    student_features: list[torch.Tensor] | None = None,
    teacher_features: list[torch.Tensor] | None = None,
) -> LossTerms:
    """The paper's total objective. Maps: (B, 1, H, W) in [0, 1]. Without features (no feature
    teacher) the feature term is off: total = w_task [(1 - w_ssim) L_task + w_ssim L_SSIM]."""
    task = hard_negative_l1(student_map, teacher_map, config.w_max)
    ssim_term = 1.0 - ssim(student_map, teacher_map)
    total = config.w_task * ((1.0 - config.w_ssim) * task + config.w_ssim * ssim_term)
    feat = None
    if student_features is not None and teacher_features is not None:
        feat = feature_imitation(student_features, teacher_features)
        total = total + config.w_feat * feat
    return LossTerms(total=total, task=task, ssim=ssim_term, feat=feat)
