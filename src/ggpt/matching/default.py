"""The weights-free default matcher: prior-initialised DIS optical flow with photometric certainty.

For an ordered pair (i, k) with an initial warp P (the prior's points of view i projected into
view k):

1. warp image k into the frame of view i along P, so that what is left to find is a small,
   locally translational residual even under perspective and scale change;
2. remove the residual's global part (the prior's camera error shifts everything alike) by phase
   correlation of image i and the warped image k: a shift s in view i becomes P <- P + J s, with J
   the median Jacobian of P (so P needs no extrapolation beyond the image border);
3. find the remaining residual flow r with OpenCV's DIS optical flow (coarse to fine) and
   compose: T(u) = P(u + r(u));
4. certainty from photometric agreement: NCC of the windows of image i and image k sampled at T,
   times a texture weight (flat windows match anything), zero outside view k; ``match_views``
   then folds in forward-backward agreement, C * exp(-E^2 / 2 sigma^2) with E the cycle error
   (most wrong matches that look right are 2-5 px near misses, which the cycle error exposes).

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
from ggpt.matching.photometric import local_ncc, remap, to_gray_u8


@dataclass
class DISMatcherConfig:
    """Options of the default matcher (OpenCV DIS optical flow + NCC certainty)."""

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
    cycle_sigma_px: float = 1.0  # match_views multiplies C by exp(-E^2 / 2 sigma^2), E the cycle error


class DISMatcher:
    """Prior-initialised DIS optical flow; see the module docstring."""

    def __init__(self, config: DISMatcherConfig | None = None) -> None:
        self.config = config or DISMatcherConfig()
        c = self.config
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
        self.cycle_sigma_px = self.config.cycle_sigma_px

    def match(self, image_i: Tensor, image_k: Tensor, init: Tensor | None = None) -> PairMatch:
        """Match view i to view k; ``init`` (H, W, 2) is the starting warp in pixels of view k."""
        a = image_i.detach().cpu().numpy().astype(np.float32)
        b = image_k.detach().cpu().numpy().astype(np.float32)
        h, w = a.shape[:2]
        grid = np.stack(np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32)), axis=-1)
        warp = grid.copy() if init is None else init.detach().cpu().numpy().astype(np.float32)
        warp = np.nan_to_num(warp, nan=-1.0, posinf=-1.0, neginf=-1.0)
        gray_a, gray_b = to_gray_u8(a), to_gray_u8(b)
        if self.config.global_shift:
            warp = self._shift(gray_a, gray_b, warp, grid)
        for _ in range(1 + self.config.passes):
            residual = self._dis.calc(gray_a, remap(gray_b, warp), None)
            warp = remap(warp, grid + residual)
        certainty = self._certainty(gray_a, gray_b, warp)
        return PairMatch(torch.from_numpy(warp), torch.from_numpy(certainty))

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
        return (photo * texture * inside).astype(np.float32)


@register_matcher("default")
def _build_default(config) -> DISMatcher:
    return DISMatcher(config.default)
