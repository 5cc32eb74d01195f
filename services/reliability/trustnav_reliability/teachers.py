"""The distillation teachers: an open-vocabulary CLIPSeg teacher for M and a DINOv2 feature teacher.

Both load from a local checkpoint directory only (nothing is downloaded); the default material-label
teacher is the simulator's, whose maps the dataset stores, so it needs no code here.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from trustnav_schemas.concepts import CONCEPT_WEIGHTS, combine_concepts

logger = logging.getLogger(__name__)

#: One prompt per Table-1 concept, as AnyTraverse scores them (the weight comes from the concept).
CONCEPT_PROMPTS: dict[str, str] = {
    "glass": "a transparent glass window or glass door",
    "flare_overexposure": "an overexposed bright light glare or lens flare",
    "reflective_surface": "a mirror or reflective surface",
    "glossy_surface": "a glossy shiny polished floor",
}

#: ImageNet statistics: DINOv2's preprocessing when the checkpoint carries no processor config.
_IMAGENET_MEAN = (0.485, 0.456, 0.406)
_IMAGENET_STD = (0.229, 0.224, 0.225)


def _checkpoint_dir(path: str | Path, what: str) -> Path:
    directory = Path(path).expanduser()
    if not directory.is_dir():
        raise FileNotFoundError(f"{what} checkpoint directory {directory} does not exist")
    if not (directory / "config.json").is_file():
        raise FileNotFoundError(
            f"{what} checkpoint {directory} has no config.json (expected a transformers "
            "save_pretrained directory)"
        )
    return directory


def _default_device() -> torch.device:
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


class ClipSegTeacher:
    """AnyTraverse-style VLM teacher: M = 1 - max_i w_i * sigmoid(CLIPSeg logit for prompt i).

    Satisfies ``trustnav_schemas.concepts.ReliabilityTeacher``. The image is scored once per
    concept prompt at the processor's resolution (352x352 for the released CLIPSeg) and the
    concept maps are resized bilinearly back to the input resolution before combining."""

    def __init__(
        self,
        path: str | Path,
        prompts: dict[str, str] | None = None,
        weights: dict[str, float] | None = None,
        device: str | torch.device | None = None,
    ) -> None:
        from transformers import CLIPSegForImageSegmentation, CLIPSegProcessor

        directory = _checkpoint_dir(path, "CLIPSeg teacher")
        self.prompts = dict(CONCEPT_PROMPTS if prompts is None else prompts)
        self.weights = dict(CONCEPT_WEIGHTS if weights is None else weights)
        missing = set(self.prompts) - set(self.weights)
        if missing:
            raise ValueError(f"prompts for concept(s) {sorted(missing)} have no weight")
        self.device = torch.device(device) if device is not None else _default_device()
        try:
            self.processor = CLIPSegProcessor.from_pretrained(directory, local_files_only=True)
            self.model = CLIPSegForImageSegmentation.from_pretrained(
                directory, local_files_only=True
            )
        except (OSError, ValueError) as exc:
            raise ValueError(
                f"cannot load a CLIPSeg model and processor from {directory}: {exc}"
            ) from exc
        self.model.to(self.device).eval()
        self.name = f"vlm:{directory.name}"
        logger.info("CLIPSeg teacher %s with concepts %s", directory, sorted(self.prompts))

    @torch.no_grad()
    def concept_scores(self, rgb: np.ndarray) -> dict[str, np.ndarray]:
        """rgb: uint8 (H, W, 3). Returns concept -> float32 (H, W) probability in [0, 1]."""
        _check_rgb(rgb)
        names = list(self.prompts)
        inputs = self.processor(
            text=[self.prompts[n] for n in names],
            images=[rgb] * len(names),
            padding=True,
            return_tensors="pt",
        ).to(self.device)
        logits = self.model(**inputs).logits
        # CLIPSeg squeezes the batch axis away for a single prompt.
        logits = logits.reshape(len(names), 1, *logits.shape[-2:])
        probs = F.interpolate(
            torch.sigmoid(logits.float()), size=rgb.shape[:2], mode="bilinear", align_corners=False
        )
        return {n: probs[i, 0].cpu().numpy() for i, n in enumerate(names)}

    def reliability(
        self, rgb: np.ndarray, depth: np.ndarray | None = None, material: np.ndarray | None = None
    ) -> np.ndarray:
        """rgb: uint8 (H, W, 3); depth and material are ignored (image-only teacher).
        Returns float32 (H, W) reliability in [0, 1]."""
        return combine_concepts(self.concept_scores(rgb), self.weights)


class Dinov2FeatureTeacher:
    """Frozen DINOv2 backbone giving multi-scale feature targets F_T for L_feat.

    ``layers`` picks which transformer blocks' outputs (1-based; 3, 6, 9, 12 for ViT-B, as
    ViT-Adapter taps them) supervise the student's four stages. Each is passed through the model's
    final LayerNorm so every level has the same statistics, and reshaped to its patch grid."""

    def __init__(
        self,
        path: str | Path,
        layers: Sequence[int] | None = None,
        device: str | torch.device | None = None,
    ) -> None:
        from transformers import Dinov2Model

        directory = _checkpoint_dir(path, "DINOv2 feature teacher")
        try:
            self.model = Dinov2Model.from_pretrained(directory, local_files_only=True)
        except (OSError, ValueError) as exc:
            raise ValueError(f"cannot load a DINOv2 model from {directory}: {exc}") from exc
        n = self.model.config.num_hidden_layers
        self.layers = tuple(layers) if layers is not None else _evenly_spaced_layers(n, 4)
        if not self.layers or any(not 1 <= layer <= n for layer in self.layers):
            raise ValueError(f"DINOv2 layers must be in 1..{n}, got {self.layers}")
        self.patch_size = int(self.model.config.patch_size)
        self.dim = int(self.model.config.hidden_size)
        self.mean, self.std = _processor_stats(directory)
        self.device = torch.device(device) if device is not None else _default_device()
        self.model.to(self.device).eval().requires_grad_(False)
        self.name = f"dinov2:{directory.name}"
        logger.info(
            "DINOv2 feature teacher %s, layers %s, dim %d", directory, self.layers, self.dim
        )

    def input_size(self, height: int, width: int) -> tuple[int, int]:
        """The teacher's input size for an (height, width) image: the nearest patch multiple."""
        p = self.patch_size
        return max(p, round(height / p) * p), max(p, round(width / p) * p)

    @torch.no_grad()
    def features(self, rgb: torch.Tensor) -> list[torch.Tensor]:
        """rgb: uint8 or float 0..255 (B, H, W, 3). Returns one (B, dim, h, w) map per layer,
        (h, w) = input_size(H, W) / patch_size."""
        x = rgb.to(self.device).permute(0, 3, 1, 2).float() / 255.0
        size = self.input_size(*x.shape[-2:])
        x = F.interpolate(x, size=size, mode="bilinear", align_corners=False, antialias=True)
        mean = torch.tensor(self.mean, device=x.device).view(1, 3, 1, 1)
        std = torch.tensor(self.std, device=x.device).view(1, 3, 1, 1)
        out = self.model(pixel_values=(x - mean) / std, output_hidden_states=True)
        gh, gw = size[0] // self.patch_size, size[1] // self.patch_size
        maps = []
        for layer in self.layers:
            tokens = self.model.layernorm(out.hidden_states[layer])[:, 1:]  # drop the CLS token
            maps.append(tokens.transpose(1, 2).reshape(x.shape[0], self.dim, gh, gw))
        return maps


def _evenly_spaced_layers(num_layers: int, count: int) -> tuple[int, ...]:
    """e.g. 12 layers, 4 levels -> (3, 6, 9, 12); fewer layers than levels repeats the last."""
    return tuple(max(1, round(num_layers * (i + 1) / count)) for i in range(count))


def _processor_stats(directory: Path) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Image mean/std from the checkpoint's preprocessor_config.json, else ImageNet's."""
    path = directory / "preprocessor_config.json"
    if not path.is_file():
        return _IMAGENET_MEAN, _IMAGENET_STD
    try:
        data = json.loads(path.read_text())
        mean, std = tuple(data["image_mean"]), tuple(data["image_std"])
    except (ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"{path}: cannot read image_mean/image_std: {exc}") from exc
    if len(mean) != 3 or len(std) != 3:
        raise ValueError(f"{path}: image_mean/image_std must have 3 values, got {mean}/{std}")
    return mean, std


def _check_rgb(rgb: np.ndarray) -> None:
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"rgb must be uint8 (H, W, 3), got {rgb.dtype} {rgb.shape}")


def load_reliability_teacher(spec: str, device: str | None = None) -> ClipSegTeacher | None:
    """Parse a ``--teacher`` value: ``material`` -> None (use the dataset's stored teacher maps,
    the simulator's material-label teacher), ``vlm:PATH`` -> a CLIPSeg teacher from PATH."""
    if spec == "material":
        return None
    kind, _, path = spec.partition(":")
    if kind == "vlm" and path:
        return ClipSegTeacher(path, device=device)
    raise ValueError(f"--teacher must be 'material' or 'vlm:PATH', got {spec!r}")
