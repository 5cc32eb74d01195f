"""The distilled reliability student: SegFormer MiT-B0 with depth fused at all four encoder scales.

RGB goes through transformers' MiT stages; a light strided-conv depth branch (normalised depth plus
a validity channel) is added into each stage's output, so later stages see the fused features.
"""

from __future__ import annotations

import logging
from typing import NamedTuple

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from transformers import SegformerConfig
from transformers.models.segformer.modeling_segformer import SegformerModel

from trustnav_reliability.config import StudentConfig

logger = logging.getLogger(__name__)

# MiT patch embeddings: (kernel, stride) per stage; the depth branch mirrors them so that each
# depth level has exactly its stage's spatial size.
_STAGE_KERNELS = (7, 3, 3, 3)
_STAGE_STRIDES = (4, 2, 2, 2)


class StudentOutput(NamedTuple):
    """reliability: (B, 1, H, W) in [0, 1] at input resolution (low = unreliable).
    image_tokens: F_I, (B, N_I, C_4) bottleneck features, N_I = h*w of ``token_grid``, row-major.
    reliability_tokens: F_S, (B, N_I, sub*sub) patch thumbnails of ``reliability``.
    features: the four fused stage maps (B, C_s, H/4/2^s, W/4/2^s), for feature imitation."""

    reliability: torch.Tensor
    image_tokens: torch.Tensor
    reliability_tokens: torch.Tensor
    features: tuple[torch.Tensor, ...]


def segformer_config(config: StudentConfig) -> SegformerConfig:
    """transformers' SegformerConfig for the student's MiT encoder."""
    return SegformerConfig(
        num_channels=3,
        num_encoder_blocks=4,
        depths=list(config.depths),
        sr_ratios=list(config.sr_ratios),
        hidden_sizes=list(config.hidden_sizes),
        patch_sizes=list(_STAGE_KERNELS),
        strides=list(_STAGE_STRIDES),
        num_attention_heads=list(config.num_attention_heads),
        mlp_ratios=[config.mlp_ratio] * 4,
        drop_path_rate=config.drop_path_rate,
        reshape_last_stage=True,
    )


def normalize_rgb(rgb: torch.Tensor, config: StudentConfig) -> torch.Tensor:
    """rgb: uint8 or float in 0..255, (B, H, W, 3) channels-last. Returns float32 (B, 3, H, W)."""
    x = rgb.permute(0, 3, 1, 2).float() / 255.0
    mean = torch.tensor(config.rgb_mean, dtype=x.dtype, device=x.device).view(1, 3, 1, 1)
    std = torch.tensor(config.rgb_std, dtype=x.dtype, device=x.device).view(1, 3, 1, 1)
    return (x - mean) / std


def encode_depth(depth: torch.Tensor, config: StudentConfig) -> torch.Tensor:
    """depth: float (B, H, W) metres; NaN, inf and <= 0 are invalid. Returns float32 (B, 2, H, W):
    channel 0 normalised depth in [0, 1] (0 where invalid), channel 1 validity (1 valid, 0 not).

    Invalid depth is zero-filled and flagged rather than interpolated: a hole is evidence (glass,
    glare and black surfaces make stereo fail), and the validity channel lets the network use it."""
    d = depth.float()
    valid = torch.isfinite(d) & (d > 0)
    clipped = torch.where(valid, d, torch.ones_like(d)).clamp(
        config.depth_min_m, config.depth_max_m
    )
    if config.depth_encoding == "inverse":
        norm = config.depth_min_m / clipped
    else:
        norm = clipped / config.depth_max_m
    norm = torch.where(valid, norm, torch.zeros_like(norm))
    return torch.stack([norm, valid.to(norm.dtype)], dim=1)


class DepthBranch(nn.Module):
    """Four strided Conv-BN-ReLU levels; level s has stage s's spatial size.

    in: (B, 2, H, W) encoded depth; out: tuple of (B, depth_channels[s], H_s, W_s)."""

    def __init__(self, channels: tuple[int, ...]) -> None:
        super().__init__()
        levels = []
        in_ch = 2
        for out_ch, k, s in zip(channels, _STAGE_KERNELS, _STAGE_STRIDES, strict=True):
            levels.append(
                nn.Sequential(
                    nn.Conv2d(in_ch, out_ch, kernel_size=k, stride=s, padding=k // 2, bias=False),
                    nn.BatchNorm2d(out_ch),
                    nn.ReLU(inplace=True),
                )
            )
            in_ch = out_ch
        self.levels = nn.ModuleList(levels)

    def forward(self, depth: torch.Tensor) -> tuple[torch.Tensor, ...]:
        out = []
        x = depth
        for level in self.levels:
            x = level(x)
            out.append(x)
        return tuple(out)


class PatchTokenPool(nn.Module):
    """Torch twin of ``trustnav_schemas.concepts.reliability_patch_tokens`` (same integer block
    boundaries), written as two separable averaging matrices so it runs batched and exports to ONNX.

    in: (B, 1, H, W) map; out: (B, gh*gw, sub*sub) row-major patches of row-major thumbnails."""

    def __init__(self, size: tuple[int, int], grid: tuple[int, int], sub: int) -> None:
        super().__init__()
        self.grid, self.sub = grid, sub
        rows_m = _block_average_matrix(size[0], grid[0] * sub)
        cols_m = _block_average_matrix(size[1], grid[1] * sub)
        self.register_buffer("rows", torch.from_numpy(rows_m), persistent=False)
        self.register_buffer("cols", torch.from_numpy(cols_m), persistent=False)

    def forward(self, reliability: torch.Tensor) -> torch.Tensor:
        m = torch.nan_to_num(reliability[:, 0].float(), nan=0.0)
        thumb = self.rows @ m @ self.cols.T  # (B, gh*sub, gw*sub)
        gh, gw = self.grid
        b, sub = m.shape[0], self.sub
        return (
            thumb.reshape(b, gh, sub, gw, sub).permute(0, 1, 3, 2, 4).reshape(b, gh * gw, sub * sub)
        )


def _block_average_matrix(n: int, bins: int) -> np.ndarray:
    """(bins, n) matrix whose row b averages samples [floor(b n / bins), floor((b+1) n / bins)),
    the boundaries the numpy reference uses; an empty block (bins > n) gives a zero row, as there."""
    edges = (np.arange(bins + 1) * n / bins).astype(int)
    out = np.zeros((bins, n), dtype=np.float32)
    for b in range(bins):
        lo, hi = edges[b], edges[b + 1]
        if hi > lo:
            out[b, lo:hi] = 1.0 / (hi - lo)
    return out


class AllMlpDecoder(nn.Module):
    """SegFormer's all-MLP decoder, in NCHW with 1x1 convolutions (the same maps as its per-token
    Linear layers, without the token/NCHW transposes that make CPU upsampling copy).

    features: four (B, C_s, H_s, W_s) maps -> logits (B, 1, H_0, W_0) at stage 0's resolution."""

    def __init__(self, hidden_sizes: tuple[int, ...], width: int, dropout: float = 0.1) -> None:
        super().__init__()
        self.proj = nn.ModuleList(nn.Conv2d(c, width, kernel_size=1) for c in hidden_sizes)
        self.fuse = nn.Conv2d(width * len(hidden_sizes), width, kernel_size=1, bias=False)
        self.norm = nn.BatchNorm2d(width)
        self.dropout = nn.Dropout(dropout)
        self.classifier = nn.Conv2d(width, 1, kernel_size=1)

    def forward(self, features: list[torch.Tensor] | tuple[torch.Tensor, ...]) -> torch.Tensor:
        size = features[0].shape[-2:]
        ups = [
            F.interpolate(p(f), size=size, mode="bilinear", align_corners=False)
            for p, f in zip(self.proj, features, strict=True)
        ]
        # SegFormer concatenates the deepest stage first.
        x = self.norm(self.fuse(torch.cat(ups[::-1], dim=1)))
        return self.classifier(self.dropout(F.relu(x)))

    @torch.no_grad()
    def folded(self) -> FoldedMlpDecoder:
        """The same function for inference with the fuse conv and BatchNorm folded into the
        per-stage projections. Exact because bilinear upsampling commutes with per-pixel linear
        maps (its weights sum to one): fuse(cat(up(P_s f_s))) = sum_s up(W_s P_s f_s). The fuse
        then runs at each stage's own resolution, not 4D -> D at H/4 (about 13x fewer decoder MACs
        at 240x320)."""
        if self.training:
            raise RuntimeError("fold the decoder in eval mode (BatchNorm uses running statistics)")
        width = self.fuse.out_channels
        n = len(self.proj)
        scale = self.norm.weight / torch.sqrt(self.norm.running_var + self.norm.eps)
        shift = self.norm.bias - self.norm.running_mean * scale
        fuse = self.fuse.weight[:, :, 0, 0]  # (D, n*D), blocks ordered deepest stage first
        folded = FoldedMlpDecoder([p.in_channels for p in self.proj], width)
        for s, p in enumerate(self.proj):
            block = fuse[:, (n - 1 - s) * width : (n - s) * width]  # (D, D)
            w = scale[:, None] * (block @ p.weight[:, :, 0, 0])
            b = scale * (block @ p.bias)
            folded.proj[s].weight.copy_(w[:, :, None, None])
            folded.proj[s].bias.copy_(b + (shift if s == 0 else 0.0))
        folded.classifier.load_state_dict(self.classifier.state_dict())
        return folded.eval()


class FoldedMlpDecoder(nn.Module):
    """Inference form of AllMlpDecoder (see AllMlpDecoder.folded): logits = classifier(relu(
    sum_s up(proj_s(f_s))))."""

    def __init__(self, hidden_sizes: list[int], width: int) -> None:
        super().__init__()
        self.proj = nn.ModuleList(nn.Conv2d(c, width, kernel_size=1) for c in hidden_sizes)
        self.classifier = nn.Conv2d(width, 1, kernel_size=1)

    def forward(self, features: list[torch.Tensor] | tuple[torch.Tensor, ...]) -> torch.Tensor:
        size = features[0].shape[-2:]
        x = self.proj[0](features[0])
        for p, f in zip(self.proj[1:], features[1:], strict=True):
            x = x + F.interpolate(p(f), size=size, mode="bilinear", align_corners=False)
        return self.classifier(F.relu(x))


class ReliabilityStudent(nn.Module):
    """MiT-B0 + depth fusion at all four scales + all-MLP decoder -> sigmoid reliability map.

    forward(rgb (B, 3, H, W) normalised, depth (B, 2, H, W) from ``encode_depth``) -> StudentOutput,
    with (H, W) = (config.input_height, config.input_width)."""

    def __init__(self, config: StudentConfig) -> None:
        super().__init__()
        self.config = config
        seg_config = segformer_config(config)
        self.encoder = SegformerModel(seg_config)
        self.depth_branch = DepthBranch(config.depth_channels)
        # 1x1 projections of each depth level into its stage's width, added to the stage output.
        self.depth_fusion = nn.ModuleList(
            nn.Conv2d(dc, hc, kernel_size=1)
            for dc, hc in zip(config.depth_channels, config.hidden_sizes, strict=True)
        )
        self.decoder: nn.Module = AllMlpDecoder(config.hidden_sizes, config.decoder_hidden_size)
        size = (config.input_height, config.input_width)
        self.patch_tokens = PatchTokenPool(size, config.token_grid, config.patch_token_sub)

    def folded(self) -> ReliabilityStudent:
        """An eval-mode copy with the decoder folded for inference (same outputs, fewer MACs)."""
        if not isinstance(self.decoder, AllMlpDecoder):
            raise RuntimeError("this student's decoder is already folded")
        copy = ReliabilityStudent(self.config)
        copy.load_state_dict(self.state_dict())
        copy.eval()
        copy.decoder = copy.decoder.folded()
        return copy.to(next(self.parameters()).device)

    def forward(self, rgb: torch.Tensor, depth: torch.Tensor) -> StudentOutput:
        expected = (self.config.input_height, self.config.input_width)
        if tuple(rgb.shape[-2:]) != expected or tuple(depth.shape[-2:]) != expected:
            raise ValueError(
                f"student expects inputs at {expected}, got rgb {tuple(rgb.shape)} "
                f"and depth {tuple(depth.shape)}"
            )
        depth_levels = self.depth_branch(depth)
        features = []
        x = rgb
        for stage, fuse, d in zip(
            self.encoder.stages, self.depth_fusion, depth_levels, strict=True
        ):
            x = stage(x) + fuse(d)
            features.append(x)
        logits = self.decoder(features)  # (B, 1, H/4, W/4)
        logits = F.interpolate(logits, size=expected, mode="bilinear", align_corners=False)
        reliability = torch.sigmoid(logits)
        bottleneck = features[-1]
        image_tokens = bottleneck.flatten(2).transpose(1, 2)
        return StudentOutput(
            reliability=reliability,
            image_tokens=image_tokens,
            reliability_tokens=self.patch_tokens(reliability),
            features=tuple(features),
        )
