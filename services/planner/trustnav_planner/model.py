"""The planner's denoiser: a conditional 1D temporal U-Net over H x 3 waypoints (epsilon prediction).

Diffusion-Policy layout (Chi et al. 2023, conditional_unet1d.py): FiLM conditioning on timestep,
start velocity and goal; plus two sequential cross-attention blocks at the bottleneck over the
image feature tokens F_I and the reliability patch tokens F_S, as in the paper's Conditioning section.
"""

from __future__ import annotations

import itertools
import logging
import math
from dataclasses import asdict, dataclass, field

import torch
import torch.nn.functional as F
from torch import nn

logger = logging.getLogger(__name__)


@dataclass
class DenoiserConfig:
    """Architecture of the denoiser. Shapes: trajectory (B, horizon, 3)."""

    # Trajectory
    horizon: int = 32  # H waypoints
    dt_s: float = 0.1  # time between waypoints [s]
    # Temporal U-Net: one level per entry of down_dims, each halves the length. The default
    # (0.29M parameters) keeps a K=16, 7-step guided plan within the planner's 50 ms budget on 2
    # CPU cores through ONNX Runtime (`trustnav bench planner`, docs/BENCHMARKS.md); a forward of
    # the (32, 64, 128) variant (1.25M) costs about 3x as much at K=16 on one thread.
    down_dims: tuple[int, ...] = (16, 32, 64)
    # Residual blocks per down and per up level (Diffusion Policy: 2). At these sizes a forward
    # costs per layer more than per channel: one block per level was ~20 % faster at K=16 for the
    # same validation loss and test metrics (services/planner/README.md, "Speed").
    blocks_per_level: int = 1
    kernel_size: int = 5
    n_groups: int = 4  # GroupNorm groups in every conv block
    time_embed_dim: int = 32
    cond_embed_dim: int = 64  # FiLM conditioning vector (timestep + v0 + goal) width
    # Bottleneck cross-attention over the observation tokens.
    image_token_dim: int = 256  # C_I
    n_image_tokens: int = 80  # N_I (8 x 10 grid)
    reliability_token_dim: int = 64  # C_S
    n_reliability_tokens: int = 80  # N_S
    attention_heads: int = 4
    use_image: bool = True  # cross-attention over F_I
    use_reliability: bool = True  # cross-attention over F_S (off: --no-reliability)

    def __post_init__(self) -> None:
        self.down_dims = tuple(int(d) for d in self.down_dims)
        if self.horizon < 4:
            raise ValueError(f"horizon must be >= 4 waypoints, got {self.horizon}")
        if not self.down_dims:
            raise ValueError("down_dims needs at least one level")
        if self.horizon % (2 ** (len(self.down_dims) - 1)) != 0:
            raise ValueError(
                f"horizon {self.horizon} must be divisible by 2**(len(down_dims)-1) = "
                f"{2 ** (len(self.down_dims) - 1)} so each U-Net level halves it exactly"
            )
        if self.dt_s <= 0:
            raise ValueError(f"dt_s must be > 0 s, got {self.dt_s}")
        if self.kernel_size < 1 or self.kernel_size % 2 == 0:
            raise ValueError(f"kernel_size must be odd and >= 1, got {self.kernel_size}")
        for d in self.down_dims:
            if d % self.n_groups != 0:
                raise ValueError(
                    f"every down_dims entry must be divisible by n_groups={self.n_groups}, got {d}"
                )
        if self.down_dims[-1] % self.attention_heads != 0:
            raise ValueError(
                f"bottleneck width {self.down_dims[-1]} must be divisible by attention_heads={self.attention_heads}"
            )
        for name in (
            "blocks_per_level",
            "time_embed_dim",
            "cond_embed_dim",
            "image_token_dim",
            "reliability_token_dim",
            "n_image_tokens",
            "n_reliability_tokens",
            "attention_heads",
        ):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.time_embed_dim % 2 != 0:
            raise ValueError(
                f"time_embed_dim must be even (sin/cos halves), got {self.time_embed_dim}"
            )

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> DenoiserConfig:
        known = set(cls.__dataclass_fields__)
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"unknown DenoiserConfig field(s) {sorted(unknown)}")
        # Cards written before the field existed describe Diffusion Policy's two blocks per level.
        return cls(**{"blocks_per_level": 2, **data})


@dataclass
class ObservationContext:
    """Key/value projections of the observation tokens, computed once per plan and reused at every
    denoising step. Each entry: (keys, values), both (B or 1, heads, N, head_dim)."""

    image: tuple[torch.Tensor, torch.Tensor] | None = None
    reliability: tuple[torch.Tensor, torch.Tensor] | None = None
    extra: dict = field(default_factory=dict)


class SinusoidalPosEmb(nn.Module):
    """Timestep t (B,) -> (B, dim) sinusoidal embedding (Vaswani et al. 2017)."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        half = dim // 2
        freqs = torch.exp(
            -math.log(10000.0) * torch.arange(half, dtype=torch.float32) / max(half - 1, 1)
        )
        self.register_buffer("freqs", freqs, persistent=False)

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        arg = t.float()[:, None] * self.freqs[None, :]
        return torch.cat([arg.sin(), arg.cos()], dim=-1)


class Conv1dBlock(nn.Module):
    """Conv1d -> GroupNorm -> SiLU. (B, C_in, L) -> (B, C_out, L).

    SiLU instead of Diffusion Policy's Mish: same shape of curve, but torch's CPU Mish kernel was
    20-30x slower than SiLU at these sizes."""

    def __init__(self, c_in: int, c_out: int, kernel_size: int, n_groups: int) -> None:
        super().__init__()
        self.block = nn.Sequential(
            nn.Conv1d(c_in, c_out, kernel_size, padding=kernel_size // 2),
            nn.GroupNorm(n_groups, c_out),
            nn.SiLU(),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.block(x)


class ConditionalResidualBlock1D(nn.Module):
    """Two conv blocks with FiLM between them (Perez et al. 2018, https://arxiv.org/abs/1709.07871):
    the conditioning vector gives a per-channel scale and bias.

    x: (B, C_in, L), cond: (B, cond_dim) -> (B, C_out, L).
    """

    def __init__(
        self, c_in: int, c_out: int, cond_dim: int, kernel_size: int, n_groups: int
    ) -> None:
        super().__init__()
        self.first = Conv1dBlock(c_in, c_out, kernel_size, n_groups)
        self.second = Conv1dBlock(c_out, c_out, kernel_size, n_groups)
        self.film = nn.Sequential(nn.SiLU(), nn.Linear(cond_dim, 2 * c_out))
        self.residual = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        h = self.first(x)
        scale, bias = self.film(cond).unsqueeze(-1).chunk(2, dim=1)
        h = h * (1.0 + scale) + bias  # 1 + scale: an untrained FiLM starts as the identity
        return self.second(h) + self.residual(x)


class CrossAttention1D(nn.Module):
    """Pre-norm residual cross-attention from the bottleneck sequence to observation tokens.

    Queries: x (B, C, L). Tokens: (B or 1, N, C_token). The key/value projection is split out
    (``project``) so that a planner computes it once per observation, not once per step.
    """

    def __init__(self, dim: int, token_dim: int, heads: int) -> None:
        super().__init__()
        self.heads = heads
        self.norm = nn.LayerNorm(dim)
        self.token_norm = nn.LayerNorm(token_dim)
        self.q = nn.Linear(dim, dim)
        self.kv = nn.Linear(token_dim, 2 * dim)
        self.out = nn.Linear(dim, dim)

    def project(self, tokens: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """tokens (B, N, C_token) -> keys, values, each (B, heads, N, dim/heads)."""
        b, n, _ = tokens.shape
        k, v = self.kv(self.token_norm(tokens)).chunk(2, dim=-1)
        shape = (b, n, self.heads, -1)
        return k.reshape(shape).transpose(1, 2), v.reshape(shape).transpose(1, 2)

    def forward(self, x: torch.Tensor, kv: tuple[torch.Tensor, torch.Tensor]) -> torch.Tensor:
        b, c, length = x.shape
        seq = x.transpose(1, 2)  # (B, L, C)
        q = self.q(self.norm(seq)).reshape(b, length, self.heads, -1).transpose(1, 2)
        k, v = kv
        if k.shape[0] != b:  # one observation shared by all K candidates
            k, v = k.expand(b, -1, -1, -1), v.expand(b, -1, -1, -1)
        attn = F.scaled_dot_product_attention(q, k, v)  # (B, heads, L, head_dim)
        seq = seq + self.out(attn.transpose(1, 2).reshape(b, length, c))
        return seq.transpose(1, 2)


class ConditionalUnet1D(nn.Module):
    """epsilon_theta(x_t, t, c) with c = {v0, g, F_I, F_S}.

    forward(sample (B, H, 3) normalised trajectory, timestep (B,) or scalar int,
            v0 (B, 3) start velocity [m/s, ego], goal (B, 3) [m, ego],
            context from ``encode_context``) -> predicted noise (B, H, 3).
    """

    def __init__(self, config: DenoiserConfig) -> None:
        super().__init__()
        self.config = config
        c = config
        dims = [3, *c.down_dims]
        cond_dim = c.cond_embed_dim
        self.time_embed = nn.Sequential(
            SinusoidalPosEmb(c.time_embed_dim),
            nn.Linear(c.time_embed_dim, 2 * c.time_embed_dim),
            nn.SiLU(),
            nn.Linear(2 * c.time_embed_dim, c.time_embed_dim),
        )
        # v0 and goal are small metric vectors; an MLP lets FiLM use them non-linearly.
        self.state_embed = nn.Sequential(
            nn.Linear(6, cond_dim), nn.SiLU(), nn.Linear(cond_dim, cond_dim)
        )
        self.cond_proj = nn.Linear(c.time_embed_dim + cond_dim, cond_dim)

        def res(a: int, b: int) -> ConditionalResidualBlock1D:
            return ConditionalResidualBlock1D(a, b, cond_dim, c.kernel_size, c.n_groups)

        self.down = nn.ModuleList()
        for i, (a, b) in enumerate(itertools.pairwise(dims)):
            last = i == len(c.down_dims) - 1
            downsample = nn.Identity() if last else nn.Conv1d(b, b, 3, stride=2, padding=1)
            blocks = [res(a, b)] + [res(b, b) for _ in range(c.blocks_per_level - 1)]
            self.down.append(nn.ModuleList([*blocks, downsample]))
        mid = c.down_dims[-1]
        self.mid_first = res(mid, mid)
        self.image_attn = (
            CrossAttention1D(mid, c.image_token_dim, c.attention_heads) if c.use_image else None
        )
        self.reliability_attn = (
            CrossAttention1D(mid, c.reliability_token_dim, c.attention_heads)
            if c.use_reliability
            else None
        )
        self.mid_second = res(mid, mid)
        self.up = nn.ModuleList()
        rev = list(reversed(c.down_dims))
        for a, b in itertools.pairwise(rev):
            upsample = nn.ConvTranspose1d(b, b, 4, stride=2, padding=1)
            blocks = [res(2 * a, b)] + [res(b, b) for _ in range(c.blocks_per_level - 1)]
            self.up.append(nn.ModuleList([*blocks, upsample]))
        self.final = nn.Sequential(
            Conv1dBlock(c.down_dims[0], c.down_dims[0], c.kernel_size, c.n_groups),
            nn.Conv1d(c.down_dims[0], 3, 1),
        )

    def encode_context(
        self,
        image_tokens: torch.Tensor | None = None,
        reliability_tokens: torch.Tensor | None = None,
    ) -> ObservationContext:
        """image_tokens F_I (B, N_I, C_I), reliability_tokens F_S (B, N_S, C_S); B may be 1 and is
        then shared by every sample. A token set the config does not use is ignored; one it uses must
        be given."""
        c = self.config
        ctx = ObservationContext()
        if self.image_attn is not None:
            _check_tokens("image_tokens", image_tokens, c.image_token_dim)
            ctx.image = self.image_attn.project(image_tokens)
        if self.reliability_attn is not None:
            _check_tokens("reliability_tokens", reliability_tokens, c.reliability_token_dim)
            ctx.reliability = self.reliability_attn.project(reliability_tokens)
        return ctx

    def forward(
        self,
        sample: torch.Tensor,
        timestep: torch.Tensor | int,
        v0: torch.Tensor,
        goal: torch.Tensor,
        context: ObservationContext,
    ) -> torch.Tensor:
        b = sample.shape[0]
        if not torch.is_tensor(timestep):
            timestep = torch.tensor([timestep], dtype=torch.long, device=sample.device)
        timestep = timestep.reshape(-1)
        state = torch.cat([v0, goal], dim=-1)
        # One step and one observation for all K candidates: FiLM is computed once and broadcast.
        if timestep.numel() != 1 or state.shape[0] != 1:
            timestep = timestep.expand(b) if timestep.numel() == 1 else timestep
            state = state.expand(b, -1) if state.shape[0] == 1 else state
        cond = self.cond_proj(
            torch.cat([self.time_embed(timestep), self.state_embed(state)], dim=-1)
        )

        x = sample.transpose(1, 2)  # (B, 3, H): channels = x, y, z
        skips = []
        for level in self.down:
            for block in level[:-1]:
                x = block(x, cond)
            skips.append(x)
            x = level[-1](x)
        x = self.mid_first(x, cond)
        if self.image_attn is not None:
            x = self.image_attn(x, context.image)
        if self.reliability_attn is not None:
            x = self.reliability_attn(x, context.reliability)
        x = self.mid_second(x, cond)
        # As in Diffusion Policy, the finest level's skip is not used: each up level consumes the
        # skip of its own length before upsampling.
        for level in self.up:
            x = torch.cat([x, skips.pop()], dim=1)
            for block in level[:-1]:
                x = block(x, cond)
            x = level[-1](x)
        return self.final(x).transpose(1, 2)


def _check_tokens(name: str, tokens: torch.Tensor | None, dim: int) -> None:
    if tokens is None:
        raise ValueError(f"{name} are required by this denoiser config but were not given")
    if tokens.ndim != 3 or tokens.shape[-1] != dim:
        raise ValueError(f"{name} must have shape (B, N, {dim}), got {tuple(tokens.shape)}")


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
