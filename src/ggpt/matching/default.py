"""The weights-free default matchers: prior-initialised optical flow with photometric certainty.

Two flows are registered, ``dis`` (OpenCV DIS on the gray images) and ``farneback`` (OpenCV
Farneback polynomial expansion on local-contrast-normalised images, which keeps faint texture
such as painted walls); the stage's ``default`` runs both and keeps, per pixel, the one with the
smaller cycle error (``ggpt.matching.stage``). For an ordered pair (i, k) with an initial warp P
(the prior's points of view i projected into view k) each of them:

1. warps image k into the frame of view i along P, so that what is left to find is a small,
   locally translational residual even under perspective and scale change;
2. removes the residual's global part (the prior's camera error shifts everything alike) by phase
   correlation of image i and the warped image k: a shift s in view i becomes P <- P + J s, with J
   the median Jacobian of P (so P needs no extrapolation beyond the image border);
3. finds the remaining residual flow r coarse to fine and composes: T(u) = P(u + r(u));
4. returns a photometric certainty: NCC of the windows of image i and image k sampled at T,
   times a texture weight (flat windows match anything), zero outside view k. ``match_views``
   then folds in the geometric evidence, the cycle error and the agreement with paths through
   third views (most wrong matches that look right are 2-5 px near misses, which those expose).

The prior only seeds the search: the returned position is where the images agree, not where the
prior points. Without a prior the initial warp is the identity.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch
from torch import Tensor

from ggpt.matching.base import PairMatch, register_matcher
from ggpt.matching.photometric import enhance, local_ncc, quantise_u8, remap, to_gray


@dataclass
class FlowMatcherConfig:
    """Options of a classical flow matcher (``flow``: OpenCV DIS or Farneback) with NCC certainty."""

    finest_scale: int = 0  # DIS pyramid level of the output (0 = full working resolution)
    patch_size: int = 8
    patch_stride: int = 4
    gd_iterations: int = 16  # gradient-descent iterations of the inverse search per patch
    variational_iterations: int = 5  # variational refinement iterations per scale
    global_shift: bool = True  # step 2 (phase correlation) before DIS
    min_shift_response: float = 0.05  # phase-correlation peak below which the shift is not trusted
    passes: int = 0  # re-warp along the current estimate and refine again this many extra times
    ncc_radius: int = 7  # certainty window half-size (15 x 15)
    ncc_floor: float = 0.3  # NCC at (or below) which the certainty is zero; 1 maps to one
    texture_std: float = 0.01  # gray-level std (of [0, 1]) at which the texture weight is one half
    certainty_power: float = 0.5  # certainty = (photometric agreement x texture) ** power (chosen on the dev split)
    enhance: bool = False  # match local-contrast-normalised images (faint texture) instead of raw gray
    noise_sigma: float = 1.5  # enhancement: Gaussian against per-image sensor noise (px)
    context_sigma: float = 8.0  # enhancement: local mean / std window (px)
    contrast_floor: float = 0.002  # enhancement: std floor (gray levels of [0, 1])
    flow: str = "dis"  # residual flow: "dis" (OpenCV DIS) or "farneback" (polynomial expansion)
    farneback_window: int = 31
    farneback_levels: int = 3
    farneback_iterations: int = 5
    farneback_poly_n: int = 7
    farneback_poly_sigma: float = 1.5


class FlowMatcher:
    """Prior-initialised optical flow (DIS or Farneback); see the module docstring."""

    consistency_weighting = True  # the certainty is photometric only: match_views adds the geometric evidence

    def __init__(self, config: FlowMatcherConfig | None = None) -> None:
        self.config = config or FlowMatcherConfig()
        c = self.config
        if c.flow not in ("dis", "farneback"):
            raise ValueError(f"FlowMatcherConfig.flow: expected 'dis' or 'farneback', got {c.flow!r}")
        dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
        dis.setFinestScale(c.finest_scale)
        dis.setPatchSize(c.patch_size)
        dis.setPatchStride(c.patch_stride)
        dis.setGradientDescentIterations(c.gd_iterations)
        dis.setVariationalRefinementIterations(c.variational_iterations)
        dis.setUseMeanNormalization(True)
        dis.setUseSpatialPropagation(True)
        self._dis = dis
        self._window: np.ndarray | None = None

    def match(self, image_i: Tensor, image_k: Tensor, init: Tensor | None = None) -> PairMatch:
        """Match view i to view k; ``init`` (H, W, 2) is the starting warp in pixels of view k."""
        a = image_i.detach().cpu().numpy().astype(np.float32)
        b = image_k.detach().cpu().numpy().astype(np.float32)
        h, w = a.shape[:2]
        grid = np.stack(np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32)), axis=-1)
        warp = grid.copy() if init is None else init.detach().cpu().numpy().astype(np.float32)
        warp = np.nan_to_num(warp, nan=-1.0, posinf=-1.0, neginf=-1.0)
        c = self.config
        fa, fb = to_gray(a), to_gray(b)
        raw_a, raw_b = quantise_u8(fa), quantise_u8(fb)  # the certainty is always measured on these
        if c.enhance:
            gray_a, gray_b = (enhance(f, c.noise_sigma, c.context_sigma, c.contrast_floor) for f in (fa, fb))
        else:
            gray_a, gray_b = raw_a, raw_b
        if c.global_shift:
            warp = self._shift(gray_a, gray_b, warp, grid)
        for _ in range(1 + c.passes):
            residual = self._residual(gray_a, remap(gray_b, warp))
            warp = remap(warp, grid + residual)
        certainty = self._certainty(raw_a, raw_b, warp)
        return PairMatch(torch.from_numpy(warp), torch.from_numpy(certainty))

    def _residual(self, gray_a: np.ndarray, warped_b: np.ndarray) -> np.ndarray:
        c = self.config
        if c.flow == "farneback":
            return cv2.calcOpticalFlowFarneback(gray_a, warped_b, None, 0.5, c.farneback_levels, c.farneback_window,
                                                c.farneback_iterations, c.farneback_poly_n, c.farneback_poly_sigma, 0)
        return self._dis.calc(gray_a, warped_b, None)

    def _shift(self, gray_a: np.ndarray, gray_b: np.ndarray, warp: np.ndarray, grid: np.ndarray) -> np.ndarray:
        """P + J s, with s the phase-correlation shift from image i to image k warped along P."""
        a = gray_a.astype(np.float32)
        b = remap(gray_b, warp).astype(np.float32)
        if self._window is None or self._window.shape != a.shape:
            self._window = cv2.createHanningWindow(a.shape[::-1], cv2.CV_32F)
        (dx, dy), response = cv2.phaseCorrelate(a, b, self._window)
        if response < self.config.min_shift_response:
            return warp
        jac = np.stack([np.median(np.diff(warp, axis=1), axis=(0, 1)), np.median(np.diff(warp, axis=0), axis=(0, 1))],
                       axis=-1)  # columns: dP/dx, dP/dy
        return warp + (jac @ np.array([dx, dy], dtype=np.float32)).astype(np.float32)

    def _certainty(self, gray_a: np.ndarray, gray_b: np.ndarray, warp: np.ndarray) -> np.ndarray:
        c = self.config
        h, w = gray_b.shape
        fa = gray_a.astype(np.float32) / 255.0
        fb = remap(gray_b.astype(np.float32) / 255.0, warp)
        ncc, std = local_ncc(fa, fb, c.ncc_radius)
        photo = np.clip((ncc - c.ncc_floor) / (1.0 - c.ncc_floor), 0.0, 1.0)
        texture = std**2 / (std**2 + c.texture_std**2)
        x, y = warp[..., 0], warp[..., 1]
        inside = (x >= 0) & (x <= w - 1) & (y >= 0) & (y <= h - 1)
        return ((photo * texture) ** c.certainty_power * inside).astype(np.float32)


def farneback_config() -> FlowMatcherConfig:
    """The ``farneback`` member of the default ensemble: contrast-normalised images, wide windows."""
    return FlowMatcherConfig(flow="farneback", enhance=True, farneback_window=45, farneback_levels=4)


@register_matcher("dis")
def _build_dis(config) -> FlowMatcher:
    return FlowMatcher(config.dis)


@register_matcher("farneback")
def _build_farneback(config) -> FlowMatcher:
    return FlowMatcher(config.farneback)
