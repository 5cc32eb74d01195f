"""The student's configuration: network sizes, input resolution and input normalisation.

One validated dataclass, saved as JSON in every model card, so a checkpoint rebuilds its network.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any, Literal

DepthEncoding = Literal["linear", "inverse"]


@dataclass(frozen=True)
class StudentConfig:
    """MiT-B0 student with a depth branch fused at every encoder scale.

    Defaults are the paper's MiT-B0 (SegFormer-B0) at 240x320; tests shrink the widths.
    """

    # Input: the network runs at this resolution [px]; callers resize frames to it.
    input_height: int = 240
    input_width: int = 320
    # RGB normalisation (ImageNet statistics, as SegFormer was designed for); uint8/255 then this.
    rgb_mean: tuple[float, float, float] = (0.485, 0.456, 0.406)
    rgb_std: tuple[float, float, float] = (0.229, 0.224, 0.225)
    # Depth normalisation: metres clipped to [depth_min_m, depth_max_m], then mapped to [0, 1]
    # either linearly (d / max) or as inverse depth (min / d, finer resolution up close).
    depth_min_m: float = 0.1
    depth_max_m: float = 10.0
    depth_encoding: DepthEncoding = "inverse"
    # MiT encoder (transformers' SegformerConfig fields).
    depths: tuple[int, ...] = (2, 2, 2, 2)
    hidden_sizes: tuple[int, ...] = (32, 64, 160, 256)
    num_attention_heads: tuple[int, ...] = (1, 2, 5, 8)
    sr_ratios: tuple[int, ...] = (8, 4, 2, 1)
    mlp_ratio: int = 4
    drop_path_rate: float = 0.1
    # Depth branch: channels of its four strided conv levels (one per encoder stage).
    depth_channels: tuple[int, ...] = (16, 32, 64, 128)
    # All-MLP decoder width.
    decoder_hidden_size: int = 256
    # F_S: each bottleneck patch of M becomes a sub x sub thumbnail (concepts.reliability_patch_tokens).
    patch_token_sub: int = 8

    def __post_init__(self) -> None:
        for name in ("rgb_mean", "rgb_std", "depths", "hidden_sizes", "num_attention_heads"):
            object.__setattr__(self, name, tuple(getattr(self, name)))
        for name in ("sr_ratios", "depth_channels"):
            object.__setattr__(self, name, tuple(getattr(self, name)))
        if self.input_height < 32 or self.input_width < 32:
            raise ValueError(
                f"input resolution must be at least 32x32 px, got {self.input_height}x{self.input_width}"
            )
        stage_lists = {
            "depths": self.depths,
            "hidden_sizes": self.hidden_sizes,
            "num_attention_heads": self.num_attention_heads,
            "sr_ratios": self.sr_ratios,
            "depth_channels": self.depth_channels,
        }
        for name, values in stage_lists.items():
            if len(values) != 4:
                raise ValueError(f"{name} must have one entry per encoder stage (4), got {values}")
            if any(int(v) != v or v < 1 for v in values):
                raise ValueError(f"{name} must be positive integers, got {values}")
        for size, heads in zip(self.hidden_sizes, self.num_attention_heads, strict=True):
            if size % heads:
                raise ValueError(
                    f"hidden size {size} is not divisible by its {heads} attention heads"
                )
        if len(self.rgb_mean) != 3 or len(self.rgb_std) != 3 or min(self.rgb_std) <= 0:
            raise ValueError(
                f"rgb_mean/rgb_std must be 3 values with std > 0, got {self.rgb_mean}/{self.rgb_std}"
            )
        if not (0 < self.depth_min_m < self.depth_max_m) or not math.isfinite(self.depth_max_m):
            raise ValueError(
                f"need 0 < depth_min_m < depth_max_m < inf, got {self.depth_min_m}, {self.depth_max_m}"
            )
        if self.depth_encoding not in ("linear", "inverse"):
            raise ValueError(
                f"depth_encoding must be 'linear' or 'inverse', got {self.depth_encoding!r}"
            )
        if not 0.0 <= self.drop_path_rate < 1.0:
            raise ValueError(f"drop_path_rate must be in [0, 1), got {self.drop_path_rate}")
        if self.mlp_ratio < 1 or self.decoder_hidden_size < 1 or self.patch_token_sub < 1:
            raise ValueError("mlp_ratio, decoder_hidden_size and patch_token_sub must be >= 1")

    @property
    def token_grid(self) -> tuple[int, int]:
        """(rows, cols) of the bottleneck (stride 32) token grid: ceil(H/32), ceil(W/32), the
        size the MiT's padded strided convolutions produce (240x320 -> 8x10)."""
        h, w = self.input_height, self.input_width
        for stride in (4, 2, 2, 2):
            # Conv2d(k, stride, padding=k//2) with k = 7 then 3: floor((n + 2p - k) / s) + 1.
            h, w = (h - 1) // stride + 1, (w - 1) // stride + 1
        return h, w

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (tuples become lists)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "config") -> StudentConfig:
        """Build from a model card's config dict; unknown keys are an error naming ``source``."""
        known = {f.name for f in fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"{source}: unknown student config field(s) {sorted(unknown)}")
        try:
            return cls(**data)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{source}: invalid student config: {exc}") from exc
