"""Training of the planner's denoiser: DDPM epsilon loss plus the paper's auxiliary terms (smoothness,
origin anchoring, initial speed, L_safe) on the predicted clean trajectory; EMA, resumable, DDP-ready.

Image tokens F_I (and optionally F_S) are precomputed by the reliability student and read from
FEATURES/<split>.npz; this module never imports the reliability service.
"""

from __future__ import annotations

import json
import logging
import math
import os
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from trustnav_bus.progress import progress_bar
from trustnav_planner.checkpoint import CARD_FILE, save_checkpoint, save_tensors
from trustnav_planner.model import ConditionalUnet1D, DenoiserConfig
from trustnav_planner.representation import REPRESENTATIONS, Normalizer
from trustnav_planner.sampler import NoiseScheduleConfig

logger = logging.getLogger(__name__)

VARIANTS = ("full", "no-reliability", "visual-only")
TRAIN_STATE_TENSORS = "train_state.safetensors"
TRAIN_STATE_JSON = "train_state.json"
#: The student's token grid (8 x 10) and thumbnail size of F_S when it is derived from the teacher.
TOKEN_GRID = (8, 10)
TOKEN_SUB = 8
#: Waypoints closer than this in front of the camera are not "in frame" for L_safe [m].
MIN_PROJECTION_DEPTH_M = 0.1


@dataclass
class TrainConfig:
    """Everything a training run depends on; stored in the model card."""

    representation: str = "ego"
    # full: F_I + F_S conditioning and L_safe; no-reliability: no F_S conditioning (L_safe kept, it
    # is a training signal from the teacher, not an input); visual-only: the NoMaD-like baseline,
    # F_I only and no reliability anywhere (no F_S, no L_safe).
    variant: str = "full"
    steps: int = 2000
    batch_size: int = 64
    lr: float = 1e-3  # reached 3e-4's validation loss in half the steps on the 0.37M default
    weight_decay: float = 1e-4
    warmup_steps: int = 50
    grad_clip: float = 1.0
    ema_decay: float = 0.995
    # The metric terms amplify x0_hat's error (by the normaliser's half range, and 1/dt for the
    # speed), so at lambda ~ 0.1 they were ~50x the diffusion loss and it stopped falling; these
    # weights keep each term at or below L_diff at initialisation.
    lambda_smooth: float = 0.01  # lambda_1: squared second differences [m^2]
    lambda_origin: float = 0.1  # lambda_2: ||p_0||^2, ego-path only
    lambda_speed: float = 0.002  # lambda_3: ||(p_1 - p_0)/dt - v0||^2 [m^2/s^2]
    # lambda_4: mean (1 - tau_i) over waypoints in front of the camera, in [0, 1]. At 0.5 it
    # outweighed L_diff (~0.05) tenfold and pulled plans off the goal; 0.05 keeps it a nudge.
    lambda_safe: float = 0.05
    val_every: int = 200
    checkpoint_every: int = 500
    val_batches: int = 4
    seed: int = 0
    safe_map_size: tuple[int, int] = (60, 80)  # (h, w) the teacher map is area-pooled to for L_safe
    device: str = "cpu"
    denoiser: DenoiserConfig = field(default_factory=DenoiserConfig)
    schedule: NoiseScheduleConfig = field(default_factory=NoiseScheduleConfig)

    def __post_init__(self) -> None:
        if isinstance(self.denoiser, dict):
            self.denoiser = DenoiserConfig.from_dict(self.denoiser)
        if isinstance(self.schedule, dict):
            self.schedule = NoiseScheduleConfig(**self.schedule)
        self.safe_map_size = tuple(int(v) for v in self.safe_map_size)
        if self.representation not in REPRESENTATIONS:
            raise ValueError(
                f"representation must be one of {REPRESENTATIONS}, got {self.representation!r}"
            )
        if self.variant not in VARIANTS:
            raise ValueError(f"variant must be one of {VARIANTS}, got {self.variant!r}")
        for name in ("steps", "batch_size", "val_every", "checkpoint_every", "val_batches"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.warmup_steps < 0:
            raise ValueError(f"warmup_steps must be >= 0, got {self.warmup_steps}")
        if not (self.lr > 0 and math.isfinite(self.lr)):
            raise ValueError(f"lr must be > 0, got {self.lr}")
        if not 0.0 <= self.ema_decay < 1.0:
            raise ValueError(f"ema_decay must be in [0, 1), got {self.ema_decay}")
        for name in (
            "lambda_smooth",
            "lambda_origin",
            "lambda_speed",
            "lambda_safe",
            "weight_decay",
            "grad_clip",
        ):
            if not (getattr(self, name) >= 0 and math.isfinite(getattr(self, name))):
                raise ValueError(f"{name} must be finite and >= 0, got {getattr(self, name)}")
        if len(self.safe_map_size) != 2 or min(self.safe_map_size) < 2:
            raise ValueError(f"safe_map_size must be (h, w) >= 2, got {self.safe_map_size}")
        # The variant decides what the network sees, so the two cannot disagree.
        self.denoiser.use_reliability = self.variant == "full"
        self.denoiser.use_image = True

    @property
    def uses_safe_loss(self) -> bool:
        return self.variant != "visual-only" and self.lambda_safe > 0

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        known = {f.name for f in fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise ValueError(
                f"unknown TrainConfig field(s) {sorted(unknown)}; known: {sorted(known)}"
            )
        return cls(**data)


@dataclass
class PlannerArrays:
    """One split in memory. N samples, H waypoints; ego frame, SI units."""

    trajectory: np.ndarray  # (N, H, 3) [m]
    v0: np.ndarray  # (N, 3) [m/s]
    goal: np.ndarray  # (N, 3) [m]
    safe_map: np.ndarray  # (N, h, w) teacher reliability in [0, 1], area-pooled
    intrinsics: np.ndarray  # (N, 4) fx, fy, cx, cy [px] at the full image size
    image_size: tuple[int, int]  # (width, height) [px] of the full image
    T_camera_ego: np.ndarray  # (N, 4, 4) ego frame -> camera optical frame
    image_tokens: np.ndarray | None  # (N, N_I, C_I) F_I
    reliability_tokens: np.ndarray | None  # (N, N_S, C_S) F_S
    dt_s: float
    reliability_tokens_source: str = "features"

    def __len__(self) -> int:
        return self.trajectory.shape[0]


def load_features(
    path: Path, n_samples: int, need_reliability: bool
) -> tuple[np.ndarray, np.ndarray | None]:
    """FEATURES/<split>.npz: ``image_tokens`` (N, N_I, C_I) and optionally ``reliability_tokens``
    (N, N_S, C_S), row i = sample i of the split in dataset order. Raises ValueError naming the file."""
    if not path.is_file():
        raise FileNotFoundError(
            f"{path}: missing precomputed features. The planner trains on the reliability student's "
            "image tokens F_I (and F_S): write <features>/<split>.npz with 'image_tokens' (N, N_I, C_I) "
            "and optionally 'reliability_tokens' (N, N_S, C_S), row i = sample i of the split, "
            "e.g. by running the reliability student over the dataset"
        )
    try:
        with np.load(path, allow_pickle=False) as npz:
            if "image_tokens" not in npz.files:
                raise ValueError(f"{path}: no 'image_tokens' array (found {sorted(npz.files)})")
            image = np.asarray(npz["image_tokens"], dtype=np.float32)
            rel = (
                np.asarray(npz["reliability_tokens"], dtype=np.float32)
                if "reliability_tokens" in npz.files
                else None
            )
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path}: unreadable features ({exc})") from None
    for name, arr in (("image_tokens", image), ("reliability_tokens", rel)):
        if arr is None:
            continue
        if arr.ndim != 3 or arr.shape[0] != n_samples:
            raise ValueError(
                f"{path}: '{name}' must be (N={n_samples}, tokens, channels), got {arr.shape}"
            )
        if not np.isfinite(arr).all():
            raise ValueError(f"{path}: '{name}' contains NaN or infinity")
    if rel is None and need_reliability:
        logger.info("%s has no reliability_tokens: deriving F_S from the teacher maps", path)
    return image, rel


def load_split(
    data_dir: Path,
    features_dir: Path,
    split: str,
    safe_map_size: tuple[int, int],
    need_reliability: bool,
) -> PlannerArrays:
    """Read one split of a trustnav dataset plus its features into memory."""
    from trustnav_schemas.concepts import reliability_patch_tokens
    from trustnav_schemas.dataset import open_dataset

    dataset = open_dataset(data_dir, split, verify="fast")
    n = len(dataset)
    if n == 0:
        raise ValueError(
            f"{data_dir}: split '{split}' has no usable samples (skipped: {dataset.skipped})"
        )
    width, height = dataset.manifest.resolution
    image, rel = load_features(Path(features_dir) / f"{split}.npz", n, need_reliability)
    derive_rel = need_reliability and rel is None
    traj, v0, goal, maps, intr, t_ce, rel_tokens = [], [], [], [], [], [], []
    for sample in dataset:
        traj.append(sample.trajectory)
        v0.append(sample.v0)
        goal.append(sample.goal)
        teacher = torch.from_numpy(np.clip(sample.teacher, 0.0, 1.0))[None, None]
        maps.append(F.interpolate(teacher, size=safe_map_size, mode="area")[0, 0].numpy())
        intr.append(sample.intrinsics)
        t_ce.append(np.linalg.inv(sample.T_world_camera) @ sample.T_world_ego)
        if derive_rel:
            rel_tokens.append(reliability_patch_tokens(sample.teacher, TOKEN_GRID, TOKEN_SUB))
    dataset.close()
    source = "teacher" if derive_rel else "features"
    if derive_rel:
        rel = np.stack(rel_tokens)
    return PlannerArrays(
        trajectory=np.stack(traj).astype(np.float32),
        v0=np.stack(v0).astype(np.float32),
        goal=np.stack(goal).astype(np.float32),
        safe_map=np.stack(maps).astype(np.float32),
        intrinsics=np.stack(intr).astype(np.float32),
        image_size=(width, height),
        T_camera_ego=np.stack(t_ce).astype(np.float32),
        image_tokens=image,
        reliability_tokens=rel if need_reliability else None,
        dt_s=dataset.manifest.dt_s,
        reliability_tokens_source=source if need_reliability else "none",
    )


def sample_reliability(
    positions: torch.Tensor,
    safe_map: torch.Tensor,
    intrinsics: torch.Tensor,
    image_size: tuple[int, int],
    t_camera_ego: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """tau_i: reliability bilinearly sampled where each waypoint projects into the image.

    positions (B, H, 3) ego [m]; safe_map (B, h, w); intrinsics (B, 4) at image_size (width,
    height); t_camera_ego (B, 4, 4). Returns tau (B, H) and the mask (B, H) (bool) of waypoints in
    front of the camera. A waypoint in front of the camera but outside the image takes the
    reliability of the nearest border pixel: with the paper's mean over in-frame waypoints only,
    leaving the frame zeroed the term, and at lambda_4 = 0.5 the ego-path models learned to steer
    out of view instead of to the goal (1.6-2.4 m short of it, against 0.3 m for the visual-only
    baseline, which has no L_safe)."""
    rot, trans = t_camera_ego[:, :3, :3], t_camera_ego[:, :3, 3]
    cam = positions @ rot.transpose(1, 2) + trans[:, None, :]
    z = cam[..., 2]
    fx, fy, cx, cy = (intrinsics[:, i : i + 1] for i in range(4))
    safe_z = z.clamp_min(MIN_PROJECTION_DEPTH_M)
    u = fx * cam[..., 0] / safe_z + cx
    v = fy * cam[..., 1] / safe_z + cy
    width, height = image_size
    in_front = z > MIN_PROJECTION_DEPTH_M
    # Far outside the image only the border value is read; clamping keeps grid_sample's grid finite.
    u = u.clamp(-1.0, float(width))
    v = v.clamp(-1.0, float(height))
    # Pixel centres at integer u (OpenCV); align_corners=False maps the image edges to -1 and +1, so
    # the pooled map is sampled at the same place as the full-resolution one would be.
    grid = torch.stack([(2 * u + 1) / width - 1, (2 * v + 1) / height - 1], dim=-1)[
        :, None
    ]  # (B, 1, H, 2)
    tau = F.grid_sample(
        safe_map[:, None], grid, mode="bilinear", padding_mode="border", align_corners=False
    )
    return tau[:, 0, 0], in_front


def auxiliary_losses(
    positions: torch.Tensor,
    v0: torch.Tensor,
    dt_s: float,
    representation: str,
    weight: torch.Tensor,
    reliability: tuple[torch.Tensor, torch.Tensor] | None,
) -> dict[str, torch.Tensor]:
    """The paper's auxiliary terms on the predicted clean trajectory, each a scalar.

    positions (B, H, 3) ego [m] decoded from x0_hat; v0 (B, 3); weight (B,) per-sample weight
    (abar_t^2: x0_hat's error grows as sqrt((1 - abar_t) / abar_t), so the terms speak where the
    clean estimate means something); reliability (tau (B, H), in_front (B, H)) from
    sample_reliability."""

    def weighted(per_sample: torch.Tensor) -> torch.Tensor:
        return (weight * per_sample).sum() / weight.sum().clamp_min(1e-8)

    second = positions[:, 2:] - 2 * positions[:, 1:-1] + positions[:, :-2]
    losses = {"smooth": weighted((second**2).sum(-1).mean(-1))}
    losses["origin"] = (
        weighted((positions[:, 0] ** 2).sum(-1))
        if representation == "ego"
        else positions.new_zeros(())
    )
    losses["speed"] = weighted((((positions[:, 1] - positions[:, 0]) / dt_s - v0) ** 2).sum(-1))
    if reliability is not None:
        tau, in_front = reliability
        mask = in_front.float()
        per_sample = ((1 - tau) * mask).sum(-1) / mask.sum(-1).clamp_min(1.0)
        losses["safe"] = weighted(per_sample)
    else:
        losses["safe"] = positions.new_zeros(())
    return losses


class TrainingModule(nn.Module):
    """Wraps the denoiser so one forward covers token projection and denoising (what DDP needs)."""

    def __init__(self, model: ConditionalUnet1D) -> None:
        super().__init__()
        self.model = model

    def forward(
        self,
        x_t: torch.Tensor,
        t: torch.Tensor,
        v0: torch.Tensor,
        goal: torch.Tensor,
        image_tokens: torch.Tensor | None,
        reliability_tokens: torch.Tensor | None,
    ) -> torch.Tensor:
        return self.model(
            x_t, t, v0, goal, self.model.encode_context(image_tokens, reliability_tokens)
        )


class Ema:
    """Exponential moving average of the parameters (buffers copied), warmed up as (1+n)/(10+n)."""

    def __init__(self, model: nn.Module, decay: float) -> None:
        self.decay = decay
        self.shadow = {k: v.detach().clone() for k, v in model.state_dict().items()}

    @torch.no_grad()
    def update(self, model: nn.Module, step: int) -> None:
        decay = min(self.decay, (1 + step) / (10 + step))
        for k, v in model.state_dict().items():
            if v.dtype.is_floating_point:
                self.shadow[k].mul_(decay).add_(v.detach(), alpha=1 - decay)
            else:
                self.shadow[k].copy_(v)

    def copy_to(self, model: nn.Module) -> None:
        model.load_state_dict(self.shadow)


def learning_rate(step: int, config: TrainConfig) -> float:
    """Linear warm-up, then cosine decay to 10% of the peak."""
    if step < config.warmup_steps:
        return config.lr * (step + 1) / config.warmup_steps
    progress = (step - config.warmup_steps) / max(1, config.steps - config.warmup_steps)
    return config.lr * (0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * min(1.0, progress))))


class Batcher:
    """Moves a split to tensors once and cuts random batches from it."""

    def __init__(self, arrays: PlannerArrays, normalizer: Normalizer, device: torch.device) -> None:
        self.arrays = arrays
        self.n = len(arrays)

        def t(a: np.ndarray | None) -> torch.Tensor | None:
            return None if a is None else torch.from_numpy(np.ascontiguousarray(a)).to(device)

        self.x0 = normalizer.encode(t(arrays.trajectory))
        self.v0, self.goal = t(arrays.v0), t(arrays.goal)
        self.safe_map, self.intrinsics, self.t_ce = (
            t(arrays.safe_map),
            t(arrays.intrinsics),
            t(arrays.T_camera_ego),
        )
        self.image_tokens, self.reliability_tokens = (
            t(arrays.image_tokens),
            t(arrays.reliability_tokens),
        )

    def batch(self, index: torch.Tensor) -> dict[str, torch.Tensor | None]:
        def pick(x: torch.Tensor | None) -> torch.Tensor | None:
            return None if x is None else x[index]

        return {
            "x0": self.x0[index],
            "v0": self.v0[index],
            "goal": self.goal[index],
            "safe_map": self.safe_map[index],
            "intrinsics": self.intrinsics[index],
            "t_ce": self.t_ce[index],
            "image_tokens": pick(self.image_tokens),
            "reliability_tokens": pick(self.reliability_tokens),
        }


def compute_losses(
    module: nn.Module,
    batch: dict[str, torch.Tensor | None],
    alphas_cumprod: torch.Tensor,
    num_train_timesteps: int,
    normalizer: Normalizer,
    config: TrainConfig,
    dt_s: float,
    image_size: tuple[int, int],
    generator: torch.Generator | None = None,
) -> dict[str, torch.Tensor]:
    """DDPM loss + lambda-weighted auxiliary terms for one batch; returns every term and 'total'."""
    x0 = batch["x0"]
    b = x0.shape[0]
    device = x0.device
    t = torch.randint(0, num_train_timesteps, (b,), generator=generator, device="cpu").to(device)
    noise = torch.randn(x0.shape, generator=generator, device="cpu").to(device)
    abar = alphas_cumprod.to(device)[t].view(b, 1, 1)
    x_t = abar.sqrt() * x0 + (1 - abar).sqrt() * noise
    eps = module(
        x_t, t, batch["v0"], batch["goal"], batch["image_tokens"], batch["reliability_tokens"]
    )
    losses = {"diff": F.mse_loss(eps, noise)}
    x0_hat = (x_t - (1 - abar).sqrt() * eps) / abar.sqrt()
    positions = normalizer.decode(x0_hat)
    reliability = (
        sample_reliability(
            positions, batch["safe_map"], batch["intrinsics"], image_size, batch["t_ce"]
        )
        if config.uses_safe_loss
        else None
    )
    losses.update(
        auxiliary_losses(
            positions, batch["v0"], dt_s, config.representation, abar.view(b) ** 2, reliability
        )
    )
    losses["total"] = (
        losses["diff"]
        + config.lambda_smooth * losses["smooth"]
        + config.lambda_origin * losses["origin"]
        + config.lambda_speed * losses["speed"]
        + config.lambda_safe * (losses["safe"] if config.uses_safe_loss else 0.0)
    )
    return losses


@dataclass
class TrainResult:
    out_dir: Path
    steps: int
    train_loss: float
    val_loss: float | None
    history: list[dict[str, float]]


def _distributed() -> tuple[int, int]:
    """(rank, world size) under torchrun, (0, 1) otherwise."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not torch.distributed.is_initialized():
        backend = "nccl" if torch.cuda.is_available() else "gloo"
        torch.distributed.init_process_group(backend)
    rank = torch.distributed.get_rank() if world > 1 else 0
    return rank, world


def train(
    config: TrainConfig,
    data_dir: Path,
    out_dir: Path,
    features_dir: Path | None = None,
    resume: bool = True,
    progress: bool = True,
) -> TrainResult:
    """Train a denoiser on DATA (splits train, val) and write OUT (see checkpoint.py)."""
    data_dir, out_dir = Path(data_dir), Path(out_dir)
    features_dir = Path(features_dir) if features_dir is not None else data_dir / "features"
    rank, world = _distributed()
    if world > 1 and config.device.startswith("cuda"):
        config.device = f"cuda:{int(os.environ.get('LOCAL_RANK', '0'))}"
        torch.cuda.set_device(config.device)
    need_rel = config.variant == "full"
    train_arrays = load_split(data_dir, features_dir, "train", config.safe_map_size, need_rel)
    try:
        val_arrays = load_split(data_dir, features_dir, "val", config.safe_map_size, need_rel)
    except (ValueError, FileNotFoundError) as exc:
        logger.warning("no validation split (%s): validation loss is not reported", exc)
        val_arrays = None
    _size_denoiser(config.denoiser, data_dir, train_arrays)
    run = _Training(config, train_arrays, val_arrays, out_dir, rank, world)
    run.card_data.update(data=str(data_dir), features=str(features_dir))
    if resume and (out_dir / TRAIN_STATE_JSON).is_file():
        run.start_step, run.history = _load_train_state(
            out_dir, run.model, run.optimizer, run.ema, config
        )
        logger.info("resuming %s at step %d", out_dir, run.start_step)
    return run.fit(progress and rank == 0)


def _size_denoiser(dcfg: DenoiserConfig, data_dir: Path, arrays: PlannerArrays) -> None:
    """The denoiser's horizon, dt and token sizes from the dataset, then re-validated."""
    from trustnav_schemas.dataset import read_manifest

    manifest = read_manifest(data_dir)
    dcfg.horizon, dcfg.dt_s = manifest.horizon, manifest.dt_s
    dcfg.n_image_tokens, dcfg.image_token_dim = arrays.image_tokens.shape[1:]
    if arrays.reliability_tokens is not None:
        dcfg.n_reliability_tokens, dcfg.reliability_token_dim = arrays.reliability_tokens.shape[1:]
    dcfg.__post_init__()


class _Training:
    """One training run: the model, its optimiser and EMA, the batchers, and the loop that
    validates and writes checkpoints on rank 0."""

    def __init__(
        self,
        config: TrainConfig,
        train_arrays: PlannerArrays,
        val_arrays: PlannerArrays | None,
        out_dir: Path,
        rank: int,
        world: int,
    ) -> None:
        self.config, self.out_dir, self.rank, self.world = config, out_dir, rank, world
        self.train_arrays = train_arrays
        self.device = torch.device(config.device)
        self.normalizer = Normalizer.fit(train_arrays.trajectory, config.representation)
        torch.manual_seed(config.seed)
        self.model = ConditionalUnet1D(config.denoiser).to(self.device)
        self.optimizer = torch.optim.AdamW(
            self.model.parameters(), lr=config.lr, weight_decay=config.weight_decay
        )
        self.ema = Ema(self.model, config.ema_decay)
        self.start_step, self.history = 0, []
        self.alphas = config.schedule.ddpm().alphas_cumprod.to(torch.float32)
        self.batcher = Batcher(train_arrays, self.normalizer, self.device)
        self.val_batcher = (
            Batcher(val_arrays, self.normalizer, self.device) if val_arrays is not None else None
        )
        self.card_data = {
            "n_train": len(train_arrays),
            "n_val": len(val_arrays) if val_arrays is not None else 0,
            "reliability_tokens_source": train_arrays.reliability_tokens_source,
            "world_size": world,
        }

    def losses(self, module: nn.Module, index: torch.Tensor, batcher: Batcher, gen) -> dict:
        config, arrays = self.config, self.train_arrays
        return compute_losses(
            module,
            batcher.batch(index),
            self.alphas,
            config.schedule.num_train_timesteps,
            self.normalizer,
            config,
            arrays.dt_s,
            arrays.image_size,
            gen,
        )

    def fit(self, show_progress: bool) -> TrainResult:
        """Train from start_step to config.steps; returns the last losses and the history."""
        config = self.config
        module: nn.Module = TrainingModule(self.model)
        if self.world > 1:
            module = nn.parallel.DistributedDataParallel(module)
        gen = torch.Generator().manual_seed(config.seed * 1000 + self.rank + self.start_step)
        module.train()
        last_train, last_val = float("nan"), None
        bar = progress_bar(show_progress)
        with bar:
            task = bar.add_task("train planner", total=config.steps, completed=self.start_step)
            for step in range(self.start_step, config.steps):
                losses = self.step(module, step, gen)
                last_train = float(losses["total"].detach())
                done = step + 1
                if done % config.val_every == 0 or done == config.steps:
                    last_val = self.validate()
                    self.history.append(
                        {
                            "step": done,
                            "train": last_train,
                            "val": last_val if last_val is not None else float("nan"),
                            **{k: float(v.detach()) for k, v in losses.items() if k != "total"},
                        }
                    )
                    logger.info("step %d train %.4f val %s", done, last_train, last_val)
                if done % config.checkpoint_every == 0 or done == config.steps:
                    self.write(done, last_train, last_val)
                bar.update(task, advance=1, description=f"train planner loss {last_train:.4f}")
        if self.world > 1:
            torch.distributed.barrier()
        return TrainResult(self.out_dir, config.steps, last_train, last_val, self.history)

    def step(self, module: nn.Module, step: int, gen: torch.Generator) -> dict:
        """One optimiser step on a random batch; its losses (FloatingPointError if not finite)."""
        config = self.config
        for group in self.optimizer.param_groups:
            group["lr"] = learning_rate(step, config)
        index = torch.randint(0, self.batcher.n, (config.batch_size,), generator=gen)
        losses = self.losses(module, index.to(self.device), self.batcher, gen)
        self.optimizer.zero_grad(set_to_none=True)
        losses["total"].backward()
        if config.grad_clip > 0:
            nn.utils.clip_grad_norm_(self.model.parameters(), config.grad_clip)
        self.optimizer.step()
        self.ema.update(self.model, step)
        total = float(losses["total"].detach())
        if not math.isfinite(total):
            raise FloatingPointError(
                f"training loss became {total} at step {step}; terms: "
                f"{ {k: float(v) for k, v in losses.items()} }"
            )
        return losses

    def validate(self) -> float | None:
        """The EMA weights' mean loss over val_batches fixed validation batches."""
        if self.val_batcher is None:
            return None
        config = self.config
        eval_model = ConditionalUnet1D(config.denoiser).to(self.device)
        self.ema.copy_to(eval_model)
        eval_model.eval()
        gen = torch.Generator().manual_seed(12345)
        totals = []
        with torch.no_grad():
            for _ in range(config.val_batches):
                n = self.val_batcher.n
                index = torch.randint(0, n, (min(config.batch_size, n),), generator=gen)
                losses = self.losses(
                    TrainingModule(eval_model), index.to(self.device), self.val_batcher, gen
                )
                totals.append(float(losses["total"]))
        return float(np.mean(totals))

    def write(self, step: int, train_loss: float, val_loss: float | None) -> None:
        """The EMA checkpoint with its model card, and the state to resume from (rank 0)."""
        if self.rank != 0:
            return
        config = self.config
        eval_model = ConditionalUnet1D(config.denoiser)
        self.ema.copy_to(eval_model)
        card = {
            "model_id": f"planner-{config.representation}-{config.variant}-s{step}",
            "variant": config.variant,
            "representation": config.representation,
            "steps": step,
            "training": config.to_dict(),
            **self.card_data,
            "metrics": {"train_loss": train_loss, "val_loss": val_loss},
            "written_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        }
        save_checkpoint(self.out_dir, eval_model, self.normalizer, config.schedule, card)
        _save_train_state(self.out_dir, self.model, self.optimizer, step, self.history, config)


def _save_train_state(
    out_dir: Path,
    model: nn.Module,
    optimizer: torch.optim.Optimizer,
    step: int,
    history: list[dict[str, float]],
    config: TrainConfig,
) -> None:
    """Raw (non-EMA) weights and AdamW moments as safetensors, the rest as JSON: enough to resume."""
    tensors = {f"model.{k}": v for k, v in model.state_dict().items()}
    opt = optimizer.state_dict()
    for index, state in opt["state"].items():
        for name, value in state.items():
            tensors[f"optim.{index}.{name}"] = torch.as_tensor(value)
    save_tensors(out_dir / TRAIN_STATE_TENSORS, tensors)
    meta = {
        "step": step,
        "param_groups": opt["param_groups"],
        "history": history,
        "config": config.to_dict(),
    }
    tmp = out_dir / (TRAIN_STATE_JSON + ".tmp")
    tmp.write_text(json.dumps(meta, indent=1))
    tmp.replace(out_dir / TRAIN_STATE_JSON)


def _load_train_state(
    out_dir: Path,
    model: nn.Module,
    optimizer: torch.optim.Optimizer,
    ema: Ema,
    config: TrainConfig,
) -> tuple[int, list[dict[str, float]]]:
    from safetensors.torch import load_file

    from trustnav_planner.checkpoint import load_checkpoint

    meta_path = out_dir / TRAIN_STATE_JSON
    try:
        meta = json.loads(meta_path.read_text())
        saved = TrainConfig.from_dict(meta["config"])
    except (OSError, json.JSONDecodeError, KeyError, ValueError) as exc:
        raise ValueError(
            f"{meta_path}: cannot resume ({exc}); remove the directory or pass --no-resume"
        ) from None
    for name in ("representation", "variant"):
        if getattr(saved, name) != getattr(config, name):
            raise ValueError(
                f"{meta_path}: cannot resume a {name}={getattr(saved, name)!r} run as {getattr(config, name)!r}"
            )
    tensors = load_file(str(out_dir / TRAIN_STATE_TENSORS))
    model.load_state_dict(
        {k[len("model.") :]: v for k, v in tensors.items() if k.startswith("model.")}
    )
    state: dict[int, dict[str, torch.Tensor]] = {}
    for key, value in tensors.items():
        if key.startswith("optim."):
            _, index, name = key.split(".", 2)
            state.setdefault(int(index), {})[name] = value
    optimizer.load_state_dict({"state": state, "param_groups": meta["param_groups"]})
    if (out_dir / CARD_FILE).is_file():
        ema.shadow = {k: v.clone() for k, v in load_checkpoint(out_dir).model.state_dict().items()}
    return int(meta["step"]), list(meta.get("history", []))
