"""Distillation training of the reliability student: one loop, readable top to bottom.

Runs as one process, or unchanged under torchrun (DDP from its RANK/WORLD_SIZE/LOCAL_RANK
environment, DistributedSampler); only rank 0 writes checkpoints and shows progress.
"""

from __future__ import annotations

import logging
import math
import os
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from torch import nn
from torch.utils.data import DataLoader, DistributedSampler, RandomSampler, Subset

from trustnav_bus.progress import progress_bar
from trustnav_reliability.checkpoint import (
    CARD_FILE,
    CheckpointError,
    load_student,
    load_train_state,
    read_card,
    save_student,
    save_train_state,
)
from trustnav_reliability.config import StudentConfig
from trustnav_reliability.data import AugmentConfig, StudentDataset, sample_field
from trustnav_reliability.losses import FeatureAdapters, LossConfig, distillation_loss
from trustnav_reliability.metrics import ReliabilityMetrics
from trustnav_reliability.model import (
    ReliabilityStudent,
    StudentOutput,
    encode_depth,
    normalize_rgb,
)
from trustnav_reliability.teachers import Dinov2FeatureTeacher, load_reliability_teacher

logger = logging.getLogger(__name__)


@dataclass
class TrainConfig:
    """Everything a run depends on; saved in the model card."""

    out: Path
    teacher: str = "material"  # "material" (the dataset's stored maps) or "vlm:PATH"
    feature_teacher: Path | None = None  # DINOv2 checkpoint directory; None turns L_feat off
    feature_layers: tuple[int, ...] | None = None
    epochs: int = 20
    batch_size: int = 8
    lr: float = 1e-3  # peak AdamW learning rate (random init, so higher than fine-tuning's 6e-5)
    min_lr: float = 1e-5
    warmup_steps: int = 100
    weight_decay: float = 0.01
    grad_clip: float = 1.0
    num_workers: int = 2
    seed: int = 0
    resume: bool = False
    # Warm start (fine-tuning): the weights of this checkpoint directory, with a fresh optimizer
    # and schedule. Its config must equal `student`.
    init: Path | None = None
    max_steps: int | None = None  # stop early (smoke runs); None = all epochs
    device: str | None = None  # None: CUDA when present, else CPU
    progress: bool = True
    student: StudentConfig = field(default_factory=StudentConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    augment: AugmentConfig | None = field(default_factory=AugmentConfig)

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch_size < 1:
            raise ValueError(
                f"epochs and batch size must be >= 1, got {self.epochs}, {self.batch_size}"
            )
        if not 0 < self.min_lr <= self.lr:
            raise ValueError(f"need 0 < min_lr <= lr, got {self.min_lr}, {self.lr}")
        if self.warmup_steps < 0 or self.num_workers < 0 or self.grad_clip <= 0:
            raise ValueError("warmup_steps and num_workers must be >= 0, grad_clip > 0")
        if self.max_steps is not None and self.max_steps < 1:
            raise ValueError(f"max_steps must be >= 1, got {self.max_steps}")
        if self.init is not None and self.resume:
            raise ValueError(
                "--init starts a new run from a checkpoint, --resume continues one: pick one"
            )

    def to_dict(self) -> dict[str, Any]:
        return {
            "teacher": self.teacher,
            "feature_teacher": str(self.feature_teacher) if self.feature_teacher else None,
            "feature_layers": list(self.feature_layers) if self.feature_layers else None,
            "epochs": self.epochs,
            "batch_size": self.batch_size,
            "lr": self.lr,
            "min_lr": self.min_lr,
            "warmup_steps": self.warmup_steps,
            "weight_decay": self.weight_decay,
            "grad_clip": self.grad_clip,
            "seed": self.seed,
            "max_steps": self.max_steps,
            "init": str(self.init) if self.init else None,
            "loss": asdict(self.loss),
            "augment": asdict(self.augment) if self.augment else None,
        }


@dataclass
class DataSplits:
    """Training and validation samples plus what the model card records about them."""

    train: Sequence[Any]
    val: Sequence[Any]
    material_names: dict[int, str]
    info: dict[str, Any]


def open_data(directory: Path) -> DataSplits:
    """The train and val splits of a trustnav dataset directory (split by scene by the generator)."""
    from trustnav_schemas.dataset import MANIFEST_FILE, file_sha256, open_dataset

    train = open_dataset(directory, "train")
    val = open_dataset(directory, "val")
    if len(train) == 0:
        raise ValueError(f"{directory}: the dataset has no training samples")
    manifest = train.manifest
    skipped = [{"file": s.file, "reason": s.reason} for s in train.skipped + val.skipped]
    info = {
        "directory": str(Path(directory).resolve()),
        "manifest_sha256": file_sha256(Path(directory) / MANIFEST_FILE),
        "format_version": manifest.raw.get("format_version"),
        "code_version": manifest.raw.get("code_version"),
        "resolution": list(manifest.resolution),
        "material_names": {str(k): v for k, v in manifest.material_names.items()},
        "train_samples": len(train),
        "val_samples": len(val),
        "train_scenes": train.scene_ids(),
        "val_scenes": val.scene_ids(),
        "skipped_shards": skipped,
    }
    return DataSplits(train, val, dict(manifest.material_names), info)


@dataclass
class _Dist:
    rank: int
    world: int
    device: torch.device

    @property
    def main(self) -> bool:
        return self.rank == 0


def _setup_distributed(device: str | None) -> _Dist:
    """torchrun's environment contract (WORLD_SIZE, RANK, LOCAL_RANK) read in this one place."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local = int(os.environ.get("LOCAL_RANK", "0"))
    if device is None:
        device = f"cuda:{local}" if torch.cuda.is_available() else "cpu"
    dev = torch.device(device)
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if dev.type == "cuda" else "gloo")
        if dev.type == "cuda":
            torch.cuda.set_device(dev)
    return _Dist(rank, world, dev)


class _Distill(nn.Module):
    """Student plus the per-level adapters, as one module so DDP syncs both."""

    def __init__(self, student: ReliabilityStudent, adapters: FeatureAdapters | None) -> None:
        super().__init__()
        self.student = student
        self.adapters = adapters

    def forward(
        self, rgb: torch.Tensor, depth: torch.Tensor
    ) -> tuple[StudentOutput, list[torch.Tensor] | None]:
        out = self.student(rgb, depth)
        adapted = self.adapters(out.features) if self.adapters is not None else None
        return out, adapted


def lr_at(step: int, total_steps: int, cfg: TrainConfig) -> float:
    """Linear warm-up to cfg.lr, then cosine decay to cfg.min_lr at total_steps. The warm-up is
    at most a tenth of the run, so a short run still reaches its peak rate."""
    warmup = min(cfg.warmup_steps, total_steps // 10)
    if step < warmup:
        return cfg.lr * (step + 1) / warmup
    progress = min(1.0, (step - warmup) / max(1, total_steps - warmup))
    return cfg.min_lr + 0.5 * (cfg.lr - cfg.min_lr) * (1 + math.cos(math.pi * progress))


def _optimizer_tensors(opt: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict]:
    state = opt.state_dict()
    tensors = {
        f"optim.{idx}.{key}": value
        for idx, slots in state["state"].items()
        for key, value in slots.items()
        if isinstance(value, torch.Tensor)
    }
    return tensors, {"param_groups": state["param_groups"]}


def _restore_optimizer(
    opt: torch.optim.Optimizer, tensors: dict[str, torch.Tensor], meta: dict
) -> None:
    state: dict[int, dict[str, torch.Tensor]] = {}
    for name, value in tensors.items():
        if name.startswith("optim."):
            _, idx, key = name.split(".", 2)
            state.setdefault(int(idx), {})[key] = value
    opt.load_state_dict({"state": state, "param_groups": meta["optimizer"]["param_groups"]})


def _compute_teacher_maps(teacher: Any, samples: Sequence[Any], what: str) -> dict[int, np.ndarray]:
    """Run an image teacher once per sample before training (its map does not depend on the
    augmentation draw: flips are applied to the map, jitter never reaches the label). Kept as
    float16 in memory; under DDP every rank computes all maps (simple, and the VLM is opt-in)."""
    logger.info("computing %s teacher maps for %d %s samples", teacher.name, len(samples), what)
    return {
        i: teacher.reliability(sample_field(s, "rgb")).astype(np.float16)
        for i, s in enumerate(samples)
    }


def _batch_to(batch: dict[str, torch.Tensor], cfg: StudentConfig, device: torch.device):
    rgb = normalize_rgb(batch["rgb"].to(device, non_blocking=True), cfg)
    depth = encode_depth(batch["depth"].to(device, non_blocking=True), cfg)
    return rgb, depth, batch["teacher"].to(device, non_blocking=True)


@torch.no_grad()
def validate(
    module: nn.Module,
    loader: DataLoader,
    cfg: TrainConfig,
    material_names: dict[int, str],
    ddp: _Dist,
) -> dict[str, Any]:
    """Metrics (metrics.ReliabilityMetrics) and the task loss on this rank's validation shard,
    summed over ranks. Maps are compared at the student's input resolution."""
    module.eval()
    metrics = ReliabilityMetrics(material_names)
    loss_sum = torch.zeros(2, dtype=torch.float64)
    for batch in loader:
        rgb, depth, teacher = _batch_to(batch, cfg.student, ddp.device)
        out, _ = module(rgb, depth)
        terms = distillation_loss(out.reliability, teacher, cfg.loss)
        loss_sum += torch.tensor([float(terms.total) * len(rgb), len(rgb)], dtype=torch.float64)
        for m_s, m_t, mat, img in zip(
            out.reliability[:, 0].cpu().numpy(),
            teacher[:, 0].cpu().numpy(),
            batch["material"].numpy(),
            batch["rgb"].numpy(),
            strict=True,
        ):
            metrics.update(m_s, m_t, mat, img)
    state = torch.from_numpy(metrics.state.copy())
    if ddp.world > 1:
        dist.all_reduce(state)
        dist.all_reduce(loss_sum)
        metrics.state = state.numpy()
    result = metrics.result()
    result["loss"] = float(loss_sum[0] / loss_sum[1]) if loss_sum[1] > 0 else None
    return result


def fit(cfg: TrainConfig, data: DataSplits) -> dict[str, Any]:
    """Train the student on ``data`` and write cfg.out; returns the final model card."""
    ddp = _setup_distributed(cfg.device)
    try:
        return _fit(cfg, data, ddp)
    finally:
        if ddp.world > 1 and dist.is_initialized():
            dist.destroy_process_group()


def _fit(cfg: TrainConfig, data: DataSplits, ddp: _Dist) -> dict[str, Any]:
    torch.manual_seed(cfg.seed)
    out_dir = Path(cfg.out)
    resume = load_train_state(out_dir) if cfg.resume else None
    if resume is None and not cfg.resume and (out_dir / CARD_FILE).exists():
        raise CheckpointError(
            f"{out_dir} already holds a checkpoint; pass --resume to continue it or choose another --out"
        )
    if cfg.resume and resume is None:
        logger.warning("--resume: no training state in %s, starting from scratch", out_dir)
    teachers = _Teachers.load(cfg, data, ddp)
    loaders = _Loaders.build(cfg, data, ddp, teachers)
    student = ReliabilityStudent(cfg.student)
    adapters = (
        FeatureAdapters(cfg.student.hidden_sizes, teachers.features.dim)
        if teachers.features
        else None
    )
    module = _Distill(student, adapters).to(ddp.device)
    optimizer = torch.optim.AdamW(module.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    init_lineage = _load_init(cfg, student)
    start_epoch, step, history = 0, 0, []
    if resume is not None:
        start_epoch, step, history = _restore(out_dir, resume, cfg, student, adapters, optimizer)
    model: nn.Module = module
    if ddp.world > 1:
        device_ids = [ddp.device.index] if ddp.device.type == "cuda" else None
        model = nn.parallel.DistributedDataParallel(module, device_ids=device_ids)

    total_steps = cfg.epochs * len(loaders.train)
    if cfg.max_steps is not None:
        total_steps = min(total_steps, cfg.max_steps)
    started = time.monotonic()
    card: dict[str, Any] = {}
    with progress_bar(cfg.progress and ddp.main, "{task.fields[terms]}") as progress:
        for epoch in range(start_epoch, cfg.epochs):
            if step >= total_steps:
                break
            loaders.start_epoch(epoch, cfg.seed)
            model.train()
            step, train_means = _train_epoch(
                model,
                module,
                optimizer,
                loaders.train,
                teachers.features,
                cfg,
                ddp,
                progress,
                epoch,
                step,
                total_steps,
            )
            val = (
                validate(model, loaders.val, cfg, data.material_names, ddp)
                if len(data.val)
                else None
            )
            history.append({"epoch": epoch + 1, "step": step, "train": train_means, "val": val})
            if ddp.main:
                logger.info("epoch %d step %d train %s val %s", epoch + 1, step, train_means, val)
                card = _card(
                    cfg, data, ddp, history, step, time.monotonic() - started, teachers.note
                )
                if init_lineage is not None:
                    card["training"]["init_model_id"] = init_lineage[0]["model_id"]
                    card["lineage"] = init_lineage
                card["model_id"] = save_student(out_dir, student, card)
                _save_state(out_dir, optimizer, adapters, epoch, step, history)
    return card


@dataclass
class _Teachers:
    """The image teacher's maps for each split (None: the dataset's stored ones), the feature
    teacher (None: L_feat off) and a line saying which."""

    train_maps: dict[int, np.ndarray] | None
    val_maps: dict[int, np.ndarray] | None
    features: Dinov2FeatureTeacher | None
    note: str

    @classmethod
    def load(cls, cfg: TrainConfig, data: DataSplits, ddp: _Dist) -> _Teachers:
        image_teacher = load_reliability_teacher(cfg.teacher, device=str(ddp.device))
        train_maps = val_maps = None
        if image_teacher is not None:
            train_maps = _compute_teacher_maps(image_teacher, data.train, "train")
            val_maps = _compute_teacher_maps(image_teacher, data.val, "val")
            del image_teacher
        features = None
        if cfg.feature_teacher is not None:
            features = Dinov2FeatureTeacher(cfg.feature_teacher, cfg.feature_layers, ddp.device)
            note = f"on: {features.name} layers {list(features.layers)}"
        else:
            note = "off: no --feature-teacher given, L_feat is not used"
        if ddp.main:
            logger.info("feature term %s", note)
        return cls(train_maps, val_maps, features, note)


@dataclass
class _Loaders:
    """The training set with its sampler and loader, and the validation loader (this rank's
    share of the validation split)."""

    train_set: StudentDataset
    sampler: DistributedSampler | RandomSampler
    train: DataLoader
    val: DataLoader

    @classmethod
    def build(cls, cfg: TrainConfig, data: DataSplits, ddp: _Dist, teachers: _Teachers) -> _Loaders:
        size = (cfg.student.input_height, cfg.student.input_width)
        train_set = StudentDataset(
            data.train, size, cfg.augment, teachers.train_maps, seed=cfg.seed
        )
        val_indices = range(ddp.rank, len(data.val), ddp.world)
        val_set = Subset(StudentDataset(data.val, size, None, teachers.val_maps), list(val_indices))
        if ddp.world > 1:
            sampler = DistributedSampler(
                train_set, ddp.world, ddp.rank, shuffle=True, seed=cfg.seed
            )
        else:
            sampler = RandomSampler(train_set, generator=torch.Generator().manual_seed(cfg.seed))
        # BatchNorm needs more than one sample per batch; keep full batches when there are enough.
        drop_last = len(train_set) // ddp.world > cfg.batch_size
        # Workers are not persistent: each epoch's workers copy the dataset with its new epoch.
        train = DataLoader(
            train_set,
            cfg.batch_size,
            sampler=sampler,
            drop_last=drop_last,
            num_workers=cfg.num_workers,
        )
        val = DataLoader(val_set, cfg.batch_size, shuffle=False, num_workers=0)
        return cls(train_set, sampler, train, val)

    def start_epoch(self, epoch: int, seed: int) -> None:
        """Each epoch its own shuffle and its own augmentation draws."""
        if isinstance(self.sampler, DistributedSampler):
            self.sampler.set_epoch(epoch)
        else:
            self.sampler.generator = torch.Generator().manual_seed(seed + epoch)
        self.train_set.set_epoch(epoch)


def _load_init(cfg: TrainConfig, student: ReliabilityStudent) -> list[dict[str, Any]] | None:
    """--init: the student starts from a checkpoint's weights; returns that checkpoint's
    lineage (None without --init)."""
    if cfg.init is None:
        return None
    loaded, init_card = load_student(cfg.init)
    if loaded.config != cfg.student:
        raise CheckpointError(
            f"--init {cfg.init}: its student config differs from this run's "
            "(leave --student-config out to use the checkpoint's)"
        )
    student.load_state_dict(loaded.state_dict())
    logger.info("starting from the weights of %s (%s)", cfg.init, init_card.get("model_id"))
    return lineage(init_card)


def _restore(
    out_dir: Path,
    resume: tuple[dict[str, torch.Tensor], dict],
    cfg: TrainConfig,
    student: ReliabilityStudent,
    adapters: FeatureAdapters | None,
    optimizer: torch.optim.Optimizer,
) -> tuple[int, int, list]:
    """--resume: the student, adapters and optimiser as saved; returns (epoch, step, history)."""
    tensors, meta = resume
    card = read_card(out_dir)
    if card["config"] != cfg.student.to_dict():
        raise CheckpointError(
            f"{out_dir}: --resume with a different student config than the card's"
        )
    loaded, _ = load_student(out_dir)
    student.load_state_dict(loaded.state_dict())
    if adapters is not None:
        adapter_state = {
            k[len("adapters.") :]: v for k, v in tensors.items() if k.startswith("adapters.")
        }
        if not adapter_state:
            raise CheckpointError(
                f"{out_dir}: resumed run has a feature teacher, the saved one had none"
            )
        adapters.load_state_dict(adapter_state)
    _restore_optimizer(optimizer, tensors, meta)
    start_epoch, step, history = int(meta["epoch"]), int(meta["step"]), list(meta["history"])
    logger.info("resumed %s at epoch %d, step %d", out_dir, start_epoch, step)
    return start_epoch, step, history


def _train_epoch(
    model: nn.Module,
    module: nn.Module,
    optimizer: torch.optim.Optimizer,
    loader: DataLoader,
    feature_teacher: Dinov2FeatureTeacher | None,
    cfg: TrainConfig,
    ddp: _Dist,
    progress: Any,
    epoch: int,
    step: int,
    total_steps: int,
) -> tuple[int, dict[str, float]]:
    """One epoch's optimiser steps (up to total_steps); returns the step reached and the
    epoch's mean loss terms."""
    sums: dict[str, float] = {}
    batches = 0
    log_every = max(1, len(loader) // 10)
    task = progress.add_task(f"epoch {epoch + 1}/{cfg.epochs}", total=len(loader), terms="")
    for batch in loader:
        if step >= total_steps:
            break
        for group in optimizer.param_groups:
            group["lr"] = lr_at(step, total_steps, cfg)
        rgb, depth, teacher = _batch_to(batch, cfg.student, ddp.device)
        out, adapted = model(rgb, depth)
        teacher_feats = feature_teacher.features(batch["rgb"]) if feature_teacher else None
        terms = distillation_loss(out.reliability, teacher, cfg.loss, adapted, teacher_feats)
        optimizer.zero_grad(set_to_none=True)
        terms.total.backward()
        nn.utils.clip_grad_norm_(module.parameters(), cfg.grad_clip)
        optimizer.step()
        step += 1
        batches += 1
        for k, v in terms.as_floats().items():
            sums[k] = sums.get(k, 0.0) + v
        shown = " ".join(f"{k} {v / batches:.4f}" for k, v in sums.items())
        shown += f" lr {optimizer.param_groups[0]['lr']:.2e}"
        progress.update(task, advance=1, terms=shown)
        if ddp.main and not progress.console.is_terminal and batches % log_every == 0:
            # No live bar in a log file or under torchrun: a line every tenth of an epoch.
            logger.info("epoch %d step %d/%d: %s", epoch + 1, batches, len(loader), shown)
    return step, {k: v / max(1, batches) for k, v in sums.items()}


def _save_state(
    out_dir: Path,
    optimizer: torch.optim.Optimizer,
    adapters: FeatureAdapters | None,
    epoch: int,
    step: int,
    history: list,
) -> None:
    """What --resume needs beyond the student: optimiser moments, adapters, epoch and step."""
    opt_tensors, opt_meta = _optimizer_tensors(optimizer)
    if adapters is not None:
        opt_tensors.update({f"adapters.{k}": v for k, v in adapters.state_dict().items()})
    meta = {"epoch": epoch + 1, "step": step, "history": history, "optimizer": opt_meta}
    save_train_state(out_dir, opt_tensors, meta)


def lineage(card: dict[str, Any]) -> list[dict[str, Any]]:
    """What a fine-tuned student was built from, newest first: per earlier run its model id, data,
    steps, learning rate and final validation metrics (the init's own lineage follows it)."""
    training = card.get("training", {})
    data = card.get("data", {})
    entry = {
        "model_id": card.get("model_id"),
        "data": {k: data.get(k) for k in ("directory", "manifest_sha256", "train_samples")},
        "steps": training.get("steps"),
        "epochs": training.get("epochs_done"),
        "lr": training.get("lr"),
        "val": card.get("metrics", {}).get("val"),
    }
    return [entry, *card.get("lineage", [])]


def _card(
    cfg: TrainConfig,
    data: DataSplits,
    ddp: _Dist,
    history: list[dict[str, Any]],
    step: int,
    seconds: float,
    feature_note: str,
) -> dict[str, Any]:
    last_val = history[-1]["val"] if history else None
    return {
        "created_utc": datetime.now(UTC).isoformat(timespec="seconds"),
        "training": {
            **cfg.to_dict(),
            "steps": step,
            "epochs_done": history[-1]["epoch"] if history else 0,
            "world_size": ddp.world,
            "device": str(ddp.device),
            "seconds_this_run": round(seconds, 1),
        },
        "feature_term": feature_note,
        "data": data.info,
        "metrics": {
            "val": last_val,
            "note": "validation split at the student's input resolution, against the training teacher",
        },
        "history": history,
    }
