"""Student checkpoints: safetensors weights plus a JSON model card that rebuilds the network.

A checkpoint directory holds model.safetensors and model_card.json (config, data, steps, metrics);
training adds train_state.safetensors/json to resume. Nothing is pickled.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file

from trustnav_reliability.config import StudentConfig
from trustnav_reliability.model import ReliabilityStudent

logger = logging.getLogger(__name__)

CARD_FORMAT = "trustnav-reliability-student"
CARD_VERSION = 1
WEIGHTS_FILE = "model.safetensors"
CARD_FILE = "model_card.json"
STATE_FILE = "train_state.safetensors"
STATE_JSON = "train_state.json"

#: The checkpoint shipped with the package (``--ckpt`` default).
DEFAULT_CHECKPOINT = Path(__file__).resolve().parent / "checkpoints" / "default"


class CheckpointError(ValueError):
    """A checkpoint directory, card or weight file is not what it should be; the message names it."""


def _atomic_write_text(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _atomic_save_tensors(path: Path, tensors: dict[str, torch.Tensor]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    save_file({k: v.detach().contiguous().cpu() for k, v in tensors.items()}, str(tmp))
    os.replace(tmp, path)


def weights_digest(state: dict[str, torch.Tensor]) -> str:
    """sha256 over the weights in key order: the model id changes whenever a weight does."""
    digest = hashlib.sha256()
    for key in sorted(state):
        digest.update(key.encode())
        digest.update(state[key].detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()


def save_student(directory: Path, model: ReliabilityStudent, card: dict[str, Any]) -> str:
    """Write weights and card; the card gets format, version, config and model_id. Returns the id."""
    directory.mkdir(parents=True, exist_ok=True)
    state = model.state_dict()
    model_id = f"mitb0-depth-{weights_digest(state)[:12]}"
    full_card = {
        "format": CARD_FORMAT,
        "format_version": CARD_VERSION,
        "model_id": model_id,
        "config": model.config.to_dict(),
        **{k: v for k, v in card.items() if k not in ("format", "format_version", "model_id")},
    }
    _atomic_save_tensors(directory / WEIGHTS_FILE, state)
    _atomic_write_text(directory / CARD_FILE, json.dumps(full_card, indent=1, sort_keys=True))
    return model_id


def read_card(directory: str | Path) -> dict[str, Any]:
    """Parse and check DIR/model_card.json; raises CheckpointError naming the file and field."""
    path = Path(directory) / CARD_FILE
    if not path.is_file():
        raise CheckpointError(f"{path}: missing (not a reliability checkpoint directory?)")
    try:
        card = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CheckpointError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(card, dict):
        raise CheckpointError(f"{path}: expected a JSON object")
    if card.get("format") != CARD_FORMAT:
        raise CheckpointError(
            f"{path}.format: expected {CARD_FORMAT!r}, got {card.get('format')!r}"
        )
    if card.get("format_version") != CARD_VERSION:
        raise CheckpointError(
            f"{path}.format_version: this code reads {CARD_VERSION}, got {card.get('format_version')!r}"
        )
    for name, kind in (("model_id", str), ("config", dict)):
        if not isinstance(card.get(name), kind):
            raise CheckpointError(f"{path}.{name}: expected {kind.__name__}")
    return card


def load_student(
    directory: str | Path, device: str | torch.device = "cpu"
) -> tuple[ReliabilityStudent, dict[str, Any]]:
    """Rebuild the student from a checkpoint directory, in eval mode. Returns (model, card)."""
    directory = Path(directory)
    card = read_card(directory)
    try:
        config = StudentConfig.from_dict(card["config"], source=str(directory / CARD_FILE))
    except ValueError as exc:
        raise CheckpointError(str(exc)) from None
    weights_path = directory / WEIGHTS_FILE
    if not weights_path.is_file():
        raise CheckpointError(f"{weights_path}: missing")
    try:
        state = load_file(str(weights_path))
    except (OSError, ValueError, RuntimeError) as exc:
        raise CheckpointError(f"{weights_path}: unreadable safetensors ({exc})") from None
    model = ReliabilityStudent(config)
    expected = model.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    wrong = sorted(k for k in set(expected) & set(state) if expected[k].shape != state[k].shape)
    if missing or unexpected or wrong:
        raise CheckpointError(
            f"{weights_path}: weights do not fit the card's config: missing {missing[:3]}, "
            f"unexpected {unexpected[:3]}, wrong shape {wrong[:3]}"
        )
    model.load_state_dict(state)
    return model.to(device).eval(), card


def save_train_state(
    directory: Path, tensors: dict[str, torch.Tensor], meta: dict[str, Any]
) -> None:
    """Resume state: tensors (adapter weights, optimizer moments) and JSON meta (epoch, step,
    optimizer hyper-parameters)."""
    directory.mkdir(parents=True, exist_ok=True)
    _atomic_save_tensors(directory / STATE_FILE, tensors)
    _atomic_write_text(directory / STATE_JSON, json.dumps(meta, indent=1, sort_keys=True))


def load_train_state(directory: Path) -> tuple[dict[str, torch.Tensor], dict[str, Any]] | None:
    """The resume state in directory, or None when there is none."""
    tensors_path, meta_path = directory / STATE_FILE, directory / STATE_JSON
    if not tensors_path.is_file() or not meta_path.is_file():
        return None
    try:
        meta = json.loads(meta_path.read_text())
        tensors = load_file(str(tensors_path))
    except (OSError, ValueError, RuntimeError) as exc:
        raise CheckpointError(f"{directory}: unreadable train state ({exc})") from None
    return tensors, meta
