"""Planner checkpoints on disk: safetensors weights plus a JSON model card holding the denoiser
config, noise schedule, normaliser, training settings and measured metrics. Nothing is pickled.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file

from trustnav_planner.model import ConditionalUnet1D, DenoiserConfig
from trustnav_planner.representation import Normalizer
from trustnav_planner.sampler import NoiseScheduleConfig

logger = logging.getLogger(__name__)

FORMAT = "trustnav-planner"
FORMAT_VERSION = 1
WEIGHTS_FILE = "model.safetensors"
CARD_FILE = "model_card.json"


class CheckpointError(ValueError):
    """A checkpoint directory is missing a file or holds something this code cannot load."""


@dataclass
class PlannerCheckpoint:
    """A loaded planner: EMA weights in ``model``, plus what sampling needs to interpret them."""

    model: ConditionalUnet1D
    normalizer: Normalizer
    schedule: NoiseScheduleConfig
    card: dict[str, Any]

    @property
    def model_id(self) -> str:
        return str(self.card.get("model_id", "unnamed"))


def save_checkpoint(
    directory: Path,
    model: ConditionalUnet1D,
    normalizer: Normalizer,
    schedule: NoiseScheduleConfig,
    card: dict[str, Any],
) -> None:
    """Write DIR/model.safetensors and DIR/model_card.json (the card's model/format fields are set here)."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().contiguous().cpu() for k, v in model.state_dict().items()}
    tmp = directory / (WEIGHTS_FILE + ".tmp")
    save_file(state, str(tmp))
    tmp.replace(directory / WEIGHTS_FILE)
    full = {
        **card,
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "denoiser": model.config.to_dict(),
        "schedule": {
            "num_train_timesteps": schedule.num_train_timesteps,
            "beta_schedule": schedule.beta_schedule,
        },
        "normalizer": normalizer.to_dict(),
        "parameters": sum(p.numel() for p in model.parameters()),
    }
    tmp_card = directory / (CARD_FILE + ".tmp")
    tmp_card.write_text(json.dumps(full, indent=2, sort_keys=True))
    tmp_card.replace(directory / CARD_FILE)


def load_checkpoint(directory: str | Path, map_location: str = "cpu") -> PlannerCheckpoint:
    """Load a checkpoint directory; raises CheckpointError naming the file and field at fault."""
    directory = Path(directory)
    card_path, weights_path = directory / CARD_FILE, directory / WEIGHTS_FILE
    for path in (card_path, weights_path):
        if not path.is_file():
            raise CheckpointError(
                f"{path}: missing (is {directory} a planner checkpoint directory?)"
            )
    try:
        card = json.loads(card_path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise CheckpointError(f"{card_path}: not valid JSON ({exc})") from None
    if not isinstance(card, dict) or card.get("format") != FORMAT:
        raise CheckpointError(
            f"{card_path}: format must be {FORMAT!r}, got {card.get('format') if isinstance(card, dict) else card!r}"
        )
    if card.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(
            f"{card_path}: format_version {card.get('format_version')!r}, this code reads {FORMAT_VERSION}"
        )
    try:
        config = DenoiserConfig.from_dict(card["denoiser"])
        schedule = NoiseScheduleConfig(**card["schedule"])
        normalizer = Normalizer.from_dict(card["normalizer"], source=f"{card_path}: normalizer")
    except KeyError as exc:
        raise CheckpointError(f"{card_path}: missing field {exc.args[0]!r}") from None
    except (TypeError, ValueError) as exc:
        raise CheckpointError(f"{card_path}: {exc}") from None
    model = ConditionalUnet1D(config)
    try:
        state = load_file(str(weights_path), device=map_location)
        model.load_state_dict(state, strict=True)
    except (OSError, RuntimeError) as exc:
        raise CheckpointError(
            f"{weights_path}: does not match the card's denoiser config ({exc})"
        ) from None
    model.eval()
    return PlannerCheckpoint(model=model, normalizer=normalizer, schedule=schedule, card=card)


def save_tensors(path: Path, tensors: dict[str, torch.Tensor]) -> None:
    """Atomic safetensors write of a flat tensor dict."""
    tmp = Path(str(path) + ".tmp")
    save_file({k: v.detach().contiguous().cpu() for k, v in tensors.items()}, str(tmp))
    tmp.replace(path)
