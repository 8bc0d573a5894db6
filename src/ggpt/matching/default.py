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
   the median Jacobian of P; or, with ``shift_search = "ncc"``, by the shift of view k's pixels that
   maximises the NCC of band-passed images i and k looked up along P + s, searched coarse to fine
   over +-48 px (``ncc_shift``: at narrow fields of view the prior's warps are 30-100 px off);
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
    global_shift: bool = True  # step 2 (a global shift of the starting warp) before DIS
    # step 2 by "phase" correlation or a coarse-to-fine "ncc" search (``ncc_shift``); "ncc" matches more but
    # lets BA run on smooth objects that then lose pose accuracy (docs/decisions.md#flow-start-shift)
    shift_search: str = "phase"
    min_shift_response: float = 0.05  # phase-correlation peak below which the shift is not trusted
    shift_range_px: int = 48  # "ncc": the largest shift searched (px, each axis)
    shift_min_gain: float = 0.05  # "ncc": the NCC the shift must add to the unshifted warp's to be applied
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
        if c.shift_search not in ("phase", "ncc"):
            raise ValueError(f"FlowMatcherConfig.shift_search: expected 'phase' or 'ncc', got {c.shift_search!r}")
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
        if c.global_shift and c.shift_search == "ncc":
            warp = warp + ncc_shift(fa, fb, warp, c.shift_range_px, c.shift_min_gain)[0]
        elif c.global_shift:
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


def _band(gray: np.ndarray, scale: int) -> np.ndarray:
    """``gray`` reduced by ``scale`` (area) and band-passed (Gaussians of 1 and 4 px there)."""
    h, w = gray.shape
    g = cv2.resize(gray, (max(w // scale, 1), max(h // scale, 1)), interpolation=cv2.INTER_AREA) if scale > 1 else gray
    return (cv2.GaussianBlur(g, (0, 0), 1.0) - cv2.GaussianBlur(g, (0, 0), 4.0)).astype(np.float32)


def _ncc_at(a: np.ndarray, b: np.ndarray, warp: np.ndarray, mask: np.ndarray, shifts: np.ndarray) -> np.ndarray:
    """NCC between ``a[mask]`` and ``b`` looked up at ``warp[mask] + s`` for every shift s (S, 2)."""
    x = a[mask] - a[mask].mean()
    pts = warp[mask]  # (M, 2)
    out = np.empty(len(shifts), dtype=np.float64)
    for j, s in enumerate(shifts):  # one lookup of M points per shift (no full-image remap)
        p = (pts + s).astype(np.float32)
        y = cv2.remap(b, p[:, None, 0], p[:, None, 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)[:, 0]
        y = y - y.mean()
        out[j] = float((x * y).sum() / np.sqrt((x * x).sum() * (y * y).sum() + 1e-12))
    return out


def ncc_shift(gray_i: np.ndarray, gray_k: np.ndarray, warp: np.ndarray, max_shift: int = 48,
              min_gain: float = 0.05) -> tuple[np.ndarray, float, float]:
    """The global shift (in view k's pixels) that best aligns image k, looked up along ``warp``, with image i.

    The prior's camera error moves every pixel of view i's warp alike; at narrow fields of view
    can be 30-100 px, far beyond what a flow captures on smooth textures, and phase
    correlation of the whole warped image does not find it there (the silhouette and the shading
    dominate). This searches the shift directly: the NCC of band-passed images (structures of
    4-16 px) over view i's more textured half of the pixels that land inside view k, exhaustively
    at 1/8 resolution over +-``max_shift`` px, then at 1/4 and 1/2 around the best (small images:
    from the level that keeps 40 px on the short side, shifts up to a third of it). The shift is
    applied only if it raises the NCC by ``min_gain`` over the unshifted warp's at the finest level.

    Args:
        gray_i, gray_k: (H, W) float32 gray images in [0, 1]; warp: (H, W, 2) view i -> view k.
    Returns:
        the shift (2,) float32 (zero when not applied), the NCC without and with it.
    """
    h, w = gray_i.shape
    zero = np.zeros(2, dtype=np.float32)
    best = zero.copy()
    base = gain = float("nan")
    coarsest = 8  # the coarsest level keeps at least 40 px on the short side (1/8 at 388 x 518)
    while coarsest > 1 and min(h, w) / coarsest < 40:
        coarsest //= 2
    max_shift = min(max_shift, min(h, w) // 3)
    levels = [(coarsest, None)] + [(s, 1) for s in (4, 2) if s < coarsest]
    for scale, radius in levels:
        a, b = _band(gray_i, scale), _band(gray_k, scale)
        hs, ws = a.shape
        p = cv2.resize(warp, (ws, hs), interpolation=cv2.INTER_NEAREST) / scale
        inside = (p[..., 0] >= 0) & (p[..., 0] <= ws - 1) & (p[..., 1] >= 0) & (p[..., 1] <= hs - 1)
        if inside.sum() < 64:
            return zero, base, gain
        texture = cv2.GaussianBlur(a * a, (0, 0), 2.0)
        mask = inside & (texture >= np.median(texture[inside]))
        if radius is None:
            r = max_shift // scale
            grid = np.stack(np.meshgrid(np.arange(-r, r + 1), np.arange(-r, r + 1)), -1).reshape(-1, 2)
            shifts = grid.astype(np.float32)
        else:
            grid = np.stack(np.meshgrid(np.arange(-radius, radius + 1), np.arange(-radius, radius + 1)), -1)
            shifts = best / scale + grid.reshape(-1, 2).astype(np.float32)
        last = scale == levels[-1][0]
        if last:
            shifts = np.concatenate([zero[None], shifts])
        scores = _ncc_at(a, b, p, mask, shifts)
        best = shifts[int(np.argmax(scores))] * scale
        if last:
            base, gain = float(scores[0]), float(scores.max())
    if not gain >= base + min_gain:
        return zero, base, gain
    return best.astype(np.float32), base, gain


def farneback_config() -> FlowMatcherConfig:
    """The ``farneback`` member of the default ensemble: contrast-normalised images, wide windows."""
    return FlowMatcherConfig(flow="farneback", enhance=True, farneback_window=45, farneback_levels=4)


@register_matcher("dis")
def _build_dis(config) -> FlowMatcher:
    return FlowMatcher(config.dis)


@register_matcher("farneback")
def _build_farneback(config) -> FlowMatcher:
    return FlowMatcher(config.farneback)
