"""Stereo depth the way a D455 gets it: SGBM on a rectified pair, a sub-pixel refinement, then the
camera's own invalidation of textureless and saturated pixels, measured on the image, never on
labels.

SGBM's parabola fit locks disparities towards whole pixels, a bias that dominates the far-range
error at these resolutions; one Lucas-Kanade step on the intensities (a Gaussian window) removes
most of it, as a D455's own sub-pixel stage does. Matching may also run at ``scale`` times the
output's horizontal resolution (column scale*u of the matching image is output column u), with
disparities pooled back by a tent filter centred on it: twice the rays and three times the
matching, for about half the far-range error (the sim check's diffuse median relative error:
about 1.5% at scale 1, 0.7% at scale 2)."""

import logging
from dataclasses import dataclass

import numpy as np

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class StereoConfig:
    """SGBM and invalidation settings, in pixels of the matching images.

    scale: horizontal oversampling of the matching images. num_disparities: search range
    (multiple of 16; default 32 * scale); the nearest measurable depth is
    fx*scale*baseline/num_disparities (about 0.5 m with the default camera), and the left
    num_disparities/scale output columns never have depth. refine_iterations: Lucas-Kanade
    sub-pixel steps after SGBM (0: none), each moving a disparity by at most half a pixel, over a
    Gaussian window of refine_sigma pixels. texture_std: blocks whose grey-level standard
    deviation (0..255) is below this are invalid. saturation_level: a block with any pixel at or
    above this grey level is invalid. min_valid_weight: share of the pooling tent that must be
    valid."""

    scale: int = 1
    num_disparities: int | None = None
    refine_iterations: int = 1
    refine_sigma: float = 2.5
    block_size: int = 5
    texture_std: float = 3.0
    saturation_level: int = 250
    uniqueness_ratio: int = 10
    speckle_window: int = 60
    speckle_range: int = 2
    min_valid_weight: float = 0.7

    def __post_init__(self) -> None:
        if self.scale not in (1, 2, 3, 4):
            raise ValueError(f"scale must be 1..4, got {self.scale}")
        if self.num_disparities is None:
            object.__setattr__(self, "num_disparities", 32 * self.scale)
        if self.num_disparities <= 0 or self.num_disparities % 16:
            raise ValueError(
                f"num_disparities must be a positive multiple of 16, got {self.num_disparities}"
            )
        if self.block_size < 3 or self.block_size % 2 == 0:
            raise ValueError(f"block_size must be odd and >= 3, got {self.block_size}")
        if not 0 <= self.refine_iterations <= 5:
            raise ValueError(f"refine_iterations must be 0..5, got {self.refine_iterations}")
        if not 0.5 <= self.refine_sigma <= 10.0:
            raise ValueError(f"refine_sigma must be in [0.5, 10] px, got {self.refine_sigma}")
        if not 0.0 < self.min_valid_weight <= 1.0:
            raise ValueError(f"min_valid_weight must be in (0, 1], got {self.min_valid_weight}")

    @property
    def tent(self) -> np.ndarray:
        """float32 (2*scale - 1,) pooling weights over matching columns scale*u + k, |k| < scale."""
        k = np.arange(-self.scale + 1, self.scale)
        w = (self.scale - np.abs(k)).astype(np.float32)
        return w / w.sum()


def pool_columns(image: np.ndarray, scale: int) -> np.ndarray:
    """Tent-filter (H, scale*W[, C]) along x and keep columns 0, scale, 2*scale, ... -> (H, W[, C])."""
    if scale == 1:
        return image
    import cv2

    k = np.arange(-scale + 1, scale)
    w = (scale - np.abs(k)).astype(np.float32)
    kernel = (w / w.sum())[None, :]
    filtered = cv2.filter2D(image.astype(np.float32), -1, kernel, borderType=cv2.BORDER_REPLICATE)
    return filtered[:, ::scale]


class StereoMatcher:
    """Rectified grey pair (uint8, matching resolution) -> depth [m] at output resolution."""

    def __init__(self, config: StereoConfig | None = None) -> None:
        import cv2

        self.config = config or StereoConfig()
        c = self.config
        self._cv2 = cv2
        self._sgbm = cv2.StereoSGBM_create(
            minDisparity=0,
            numDisparities=c.num_disparities,
            blockSize=c.block_size,
            P1=8 * c.block_size**2,
            P2=32 * c.block_size**2,
            disp12MaxDiff=1,
            preFilterCap=31,
            uniquenessRatio=c.uniqueness_ratio,
            speckleWindowSize=c.speckle_window,
            speckleRange=c.speckle_range,
            mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY,
        )

    def image_invalid(self, left: np.ndarray) -> np.ndarray:
        """bool (H, W) at matching resolution: blocks too flat or touching saturation."""
        cv2, c = self._cv2, self.config
        g = left.astype(np.float32)
        k = (c.block_size, c.block_size)
        mean = cv2.boxFilter(g, -1, k)
        var = cv2.boxFilter(g * g, -1, k) - mean * mean
        flat = var < c.texture_std**2
        bright = (left >= c.saturation_level).astype(np.uint8)
        return flat | (cv2.dilate(bright, np.ones(k, np.uint8)) > 0)

    def refine(self, left: np.ndarray, right: np.ndarray, disp: np.ndarray) -> np.ndarray:
        """Sub-pixel refinement of float32 disparities (H, W) (NaN kept): Lucas-Kanade steps
        minimising sum_w (L(x) - R(x - d))^2 over a Gaussian window, the right image warped by
        each pixel's own disparity."""
        cv2, c = self._cv2, self.config
        if c.refine_iterations == 0:
            return disp
        h, w = left.shape
        lf, rf = left.astype(np.float32), right.astype(np.float32)
        gradient = cv2.Sobel(rf, cv2.CV_32F, 1, 0, ksize=1, scale=0.5)  # central difference
        xs = np.broadcast_to(np.arange(w, dtype=np.float32), (h, w))
        ys = np.ascontiguousarray(np.broadcast_to(np.arange(h, dtype=np.float32)[:, None], (h, w)))
        valid = np.isfinite(disp)
        d = np.where(valid, disp, 0.0).astype(np.float32)
        window = dict(ksize=(0, 0), sigmaX=c.refine_sigma)
        for _ in range(c.refine_iterations):
            mx = xs - d
            warped = cv2.remap(rf, mx, ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            g = cv2.remap(gradient, mx, ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            num = cv2.GaussianBlur(g * (warped - lf), **window)
            den = cv2.GaussianBlur(g * g, **window)
            d += np.clip(num / np.maximum(den, 1e-3), -0.5, 0.5)
        return np.where(valid, d, np.nan).astype(np.float32)

    def disparity(self, left: np.ndarray, right: np.ndarray) -> np.ndarray:
        """float32 (H, W) disparity [matching pixels], NaN where invalid: SGBM, refined."""
        if left.shape != right.shape or left.dtype != np.uint8 or left.ndim != 2:
            raise ValueError(
                f"need two uint8 grey images of one shape, got {left.shape} {left.dtype} and {right.shape}"
            )
        raw = self._sgbm.compute(left, right).astype(np.float32) / 16.0
        disp = self.refine(left, right, np.where(raw > 0.0, raw, np.nan).astype(np.float32))
        disp[self.image_invalid(left)] = np.nan
        disp[:, : self.config.num_disparities] = np.nan
        return disp

    def depth(
        self, left: np.ndarray, right: np.ndarray, fx: float, baseline_m: float
    ) -> np.ndarray:
        """Grey pair (H, scale*W) with fx in matching pixels -> float32 depth (H, W) [m], NaN
        invalid. Disparities, not depths, are pooled, so pooling does not bias depth."""
        c = self.config
        disp = self.disparity(left, right)
        valid = np.isfinite(disp)
        weight = pool_columns(valid.astype(np.float32), c.scale)
        total = pool_columns(np.where(valid, disp, 0.0), c.scale)
        mean = total / np.maximum(weight, 1e-6)
        with np.errstate(divide="ignore", invalid="ignore"):
            depth = (fx * baseline_m) / mean
        ok = (weight >= c.min_valid_weight - 1e-6) & (mean > 0)
        return np.where(ok, depth, np.nan).astype(np.float32)
