"""Reliability-map metrics against the teacher, accumulated over a dataset as plain sums.

Sums (not per-image means) so that shards, batches and DDP ranks combine exactly by addition.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping

import numpy as np

from trustnav_schemas.concepts import TAU_HARD, TAU_SOFT

logger = logging.getLogger(__name__)

RECALL_CLASSES = ("glass", "mirror", "glossy", "glare")
#: Pixels with a channel at least this are saturated (counted as glare), as the simulator's
#: material teacher marks overexposure when no rendered exposure is given.
SATURATED_RGB = 250
ECE_BINS = 10

# State vector layout: fixed slots so accumulators add elementwise.
_SLOTS = (
    ["abs_err", "n", "inter_h", "union_h", "inter_s", "union_s", "fa_hits", "fa_total"]
    + [f"rec_hits_{c}" for c in RECALL_CLASSES]
    + [f"rec_total_{c}" for c in RECALL_CLASSES]
    + [f"ece_student_{b}" for b in range(ECE_BINS)]
    + [f"ece_teacher_{b}" for b in range(ECE_BINS)]
)
_INDEX = {name: i for i, name in enumerate(_SLOTS)}


def material_classes(material: np.ndarray, rgb: np.ndarray, names: Mapping[int, str]) -> dict:
    """Boolean (H, W) masks for glass, mirror, glossy, glare and diffuse.

    glass/mirror/glossy: the simulator's material label. glare: an emitter (light source) pixel,
    or a pixel with a saturated channel (>= 250, the material teacher's overexposure test):
    overexposure whatever surface caused it, e.g. a lamp's reflection on a glossy floor (classes
    may overlap).
    diffuse: the diffuse material minus glare pixels; "none" (no surface hit) is in no class."""
    by_name = {name: mid for mid, name in names.items()}

    def of(name: str) -> np.ndarray:
        mid = by_name.get(name)
        return material == mid if mid is not None else np.zeros(material.shape, dtype=bool)

    saturated = rgb.max(axis=-1) >= SATURATED_RGB
    glare = of("emitter") | saturated
    return {
        "glass": of("glass"),
        "mirror": of("mirror"),
        "glossy": of("glossy"),
        "glare": glare,
        "diffuse": of("diffuse") & ~glare,
    }


class ReliabilityMetrics:
    """Accumulates, over (student, teacher) map pairs:

    - mae: mean |M_S - M_T|.
    - iou_tau_h / iou_tau_s: IoU of the unreliable regions {M <= tau} of student and teacher,
      pooled over all pixels (tau_h = 0.3, tau_s = 0.6).
    - recall[c]: of the pixels of class c that the teacher marks unreliable (M_T <= tau_s), the
      share the student marks unreliable (M_S <= tau_s).
    - false_alarm_diffuse: of the diffuse pixels the teacher marks reliable (M_T > tau_s), the
      share the student marks unreliable.
    - ece: calibration of M_S as a reliability probability against the teacher's soft labels:
      10 equal bins of M_S, sum over bins of (n_b / N) |mean_b M_S - mean_b M_T| (with a binary
      teacher this is the classic expected calibration error).
    A ratio with an empty denominator is None."""

    def __init__(self, material_names: Mapping[int, str]) -> None:
        self.material_names = dict(material_names)
        self.state = np.zeros(len(_SLOTS), dtype=np.float64)

    def update(
        self, student: np.ndarray, teacher: np.ndarray, material: np.ndarray, rgb: np.ndarray
    ) -> None:
        """student, teacher: float (H, W) in [0, 1]; material uint8 (H, W); rgb uint8 (H, W, 3)."""
        if not (student.shape == teacher.shape == material.shape == rgb.shape[:2]):
            raise ValueError(
                f"metric inputs disagree in shape: student {student.shape}, teacher "
                f"{teacher.shape}, material {material.shape}, rgb {rgb.shape}"
            )
        s = student.astype(np.float64)
        t = teacher.astype(np.float64)
        st = self.state
        st[_INDEX["abs_err"]] += np.abs(s - t).sum()
        st[_INDEX["n"]] += s.size
        for tau, key in ((TAU_HARD, "h"), (TAU_SOFT, "s")):
            su, tu = s <= tau, t <= tau
            st[_INDEX[f"inter_{key}"]] += np.count_nonzero(su & tu)
            st[_INDEX[f"union_{key}"]] += np.count_nonzero(su | tu)
        student_unsafe, teacher_unsafe = s <= TAU_SOFT, t <= TAU_SOFT
        classes = material_classes(material, rgb, self.material_names)
        for c in RECALL_CLASSES:
            positives = classes[c] & teacher_unsafe
            st[_INDEX[f"rec_total_{c}"]] += np.count_nonzero(positives)
            st[_INDEX[f"rec_hits_{c}"]] += np.count_nonzero(positives & student_unsafe)
        negatives = classes["diffuse"] & ~teacher_unsafe
        st[_INDEX["fa_total"]] += np.count_nonzero(negatives)
        st[_INDEX["fa_hits"]] += np.count_nonzero(negatives & student_unsafe)
        bins = np.clip((s * ECE_BINS).astype(int), 0, ECE_BINS - 1).ravel()
        base_s, base_t = _INDEX["ece_student_0"], _INDEX["ece_teacher_0"]
        st[base_s : base_s + ECE_BINS] += np.bincount(bins, weights=s.ravel(), minlength=ECE_BINS)
        st[base_t : base_t + ECE_BINS] += np.bincount(bins, weights=t.ravel(), minlength=ECE_BINS)

    def merge(self, other_state: np.ndarray) -> None:
        """Add another accumulator's ``state`` (e.g. all-reduced from DDP ranks)."""
        self.state += np.asarray(other_state, dtype=np.float64)

    def result(self) -> dict:
        """The metrics as a JSON-ready dict (the keys of ``trustnav eval reliability --json``)."""
        st = self.state

        def ratio(num: str, den: str) -> float | None:
            d = st[_INDEX[den]]
            return float(st[_INDEX[num]] / d) if d > 0 else None

        n = st[_INDEX["n"]]
        base_s, base_t = _INDEX["ece_student_0"], _INDEX["ece_teacher_0"]
        gaps = np.abs(st[base_s : base_s + ECE_BINS] - st[base_t : base_t + ECE_BINS])
        return {
            "mae": ratio("abs_err", "n"),
            "iou_tau_h": ratio("inter_h", "union_h"),
            "iou_tau_s": ratio("inter_s", "union_s"),
            "recall": {c: ratio(f"rec_hits_{c}", f"rec_total_{c}") for c in RECALL_CLASSES},
            "false_alarm_diffuse": ratio("fa_hits", "fa_total"),
            "ece": float(gaps.sum() / n) if n > 0 else None,
            "n_pixels": int(n),
        }
