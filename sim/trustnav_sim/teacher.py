"""The material-label teacher: the reliability map M the student learns, from the simulator's
exact per-pixel materials and rendered overexposure.

M = 1 - max_i w_i * concept_i over the paper's Table 1 concepts, with concept masks softened at
their borders so the student is not asked for a knife edge the image cannot show."""

import logging

import numpy as np

from trustnav_schemas.concepts import combine_concepts
from trustnav_sim.materials import MATERIAL_IDS, Material

logger = logging.getLogger(__name__)

#: Which material makes which concept of trustnav_schemas.concepts.CONCEPT_WEIGHTS present.
CONCEPT_MATERIALS: dict[str, Material] = {
    "glass": Material.GLASS,
    "reflective_surface": Material.MIRROR,
    "glossy_surface": Material.GLOSSY,
    "flare_overexposure": Material.EMITTER,
}


#: How strongly a material shows its concept. Glass, mirrors and emitters make depth wrong
#: wherever they are seen (full strength: M = 0, virtual hard obstacles). A glossy floor only
#: partly reflects and its depth is mostly right, so it shows its concept at 0.55 and lands in
#: the soft layer (M = 0.45, tau_h < M <= tau_s): at full strength every glossy floor pixel would
#: raise a wall of virtual obstacles along its ray, in the air in front of the vehicle.
CONCEPT_STRENGTH: dict[str, float] = {"glossy_surface": 0.55}


class MaterialTeacher:
    """ReliabilityTeacher from material ids (and saturation, or the RGB image when saturation is
    not given). ``border_frac``: width of the soft border as a fraction of the image width."""

    name = "material"

    def __init__(self, border_frac: float = 0.012, saturated_level: int = 250) -> None:
        if not 0.0 <= border_frac <= 0.2:
            raise ValueError(f"border_frac must be in [0, 0.2], got {border_frac}")
        self.border_frac = border_frac
        self.saturated_level = saturated_level

    def _soften(self, mask: np.ndarray) -> np.ndarray:
        """float (H, W) in [0, 1] -> itself inside, decaying smoothly over the border outside."""
        import cv2

        sigma = self.border_frac * mask.shape[1]
        if sigma <= 0 or not mask.any():
            return mask
        blurred = cv2.GaussianBlur(mask, (0, 0), sigma)
        return np.maximum(mask, np.clip(2.0 * blurred, 0.0, 1.0))

    def concepts(
        self,
        rgb: np.ndarray,
        material: np.ndarray,
        saturation: np.ndarray | None = None,
    ) -> dict[str, np.ndarray]:
        """Concept scores float32 (H, W) in [0, 1] per Table 1 concept."""
        h, w = material.shape
        scores = {}
        for concept, mat in CONCEPT_MATERIALS.items():
            strength = CONCEPT_STRENGTH.get(concept, 1.0)
            scores[concept] = (material == MATERIAL_IDS[mat]).astype(np.float32) * np.float32(
                strength
            )
        if saturation is None:
            # No rendered exposure: clipped pixels of the image itself are overexposed.
            saturation = (np.asarray(rgb).max(axis=2) >= self.saturated_level).astype(np.float32)
        elif saturation.shape != (h, w):
            raise ValueError(
                f"saturation shape {saturation.shape} does not match material {(h, w)}"
            )
        overexposed = np.clip(np.nan_to_num(saturation.astype(np.float32)), 0.0, 1.0)
        scores["flare_overexposure"] = np.maximum(scores["flare_overexposure"], overexposed)
        return {k: self._soften(v) for k, v in scores.items()}

    def reliability(
        self,
        rgb: np.ndarray,
        depth: np.ndarray | None = None,
        material: np.ndarray | None = None,
        saturation: np.ndarray | None = None,
    ) -> np.ndarray:
        """rgb uint8 (H, W, 3); material uint8 ids (H, W) (required); saturation float (H, W) in
        [0, 1] (optional). Returns M float32 (H, W) in [0, 1], low = do not trust. ``depth`` is
        not used: labels already say where depth lies."""
        if material is None:
            raise ValueError("the material teacher needs the material id image (material=...)")
        rgb = np.asarray(rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3:
            raise ValueError(f"rgb must be (H, W, 3), got {rgb.shape}")
        if material.shape != rgb.shape[:2]:
            raise ValueError(f"material shape {material.shape} does not match rgb {rgb.shape[:2]}")
        return combine_concepts(self.concepts(rgb, material, saturation))
