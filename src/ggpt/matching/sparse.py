"""Sparse features that correct the prior's initial warps before the dense flows refine them.

A dense flow started from the prior's warp only finds matches within a few pixels of it, but a
prior's pixel error grows with the focal length: 1.5 degrees of rotation error is about 10 px
at a 65 degree field of view and 30-70 px at 15-30 degrees. This module gives the flows a start
whose error does not depend on the prior's:

1. SIFT keypoints and descriptors once per view (OpenCV);
2. per ordered pair (i, k): mutual nearest neighbours under Lowe's ratio test, then a fundamental
   matrix by RANSAC (MAGSAC++) keeps the geometrically consistent ones;
3. the pose of camera k is re-estimated from those matches by PnP RANSAC against the prior's
   points of view i (so the relative pose error of the prior is gone, whatever its size), and
   view i's points are projected with it;
4. what PnP leaves (the prior's smooth depth distortion seen from another angle) is removed by a
   smoothed thin-plate interpolation of the remaining residuals at the inliers.

A pair with too few consistent matches keeps the prior's warp (``PairCorrection.method``).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np
import torch
from torch import Tensor

from ggpt.geometry.camera import project



@dataclass
class SparseConfig:
    """Options of the sparse warp correction."""

    max_features: int = 4000  # SIFT keypoints per view
    contrast_threshold: float = 0.04  # OpenCV SIFT contrastThreshold (its default; 0.02 is COLMAP's peak threshold)
    ratio: float = 0.8  # Lowe's ratio test
    ransac_px: float = 1.5  # fundamental-matrix RANSAC threshold (working-resolution pixels)
    min_matches: int = 20  # consistent matches a pair needs to be corrected
    pnp_px: float = 8.0  # PnP RANSAC threshold: generous, the prior's depth is not exact
    min_pnp_inliers: int = 15
    residual_px: float = 12.0  # residuals above this after PnP are outliers of the smooth field
    smoothing: float = 20.0  # thin-plate smoothing of the residual field
    grid_step: int = 8  # the residual field is evaluated on this grid, then upsampled


@dataclass
class Features:
    """SIFT features of one view: keypoints (P, 2) float32 (x, y), descriptors (P, 128) float32."""

    keypoints: np.ndarray
    descriptors: np.ndarray


@dataclass
class PairCorrection:
    """The corrected initial warp of one pair and how it was made.

    Attributes:
        warp: (H, W, 2) initial warp i -> k in pixels of view k.
        method: "pnp+field" (corrected), or "prior" (too few consistent matches: the prior's warp).
        matches: consistent sparse matches (after the fundamental-matrix check).
        inliers: PnP inliers among them (0 when not corrected).
        median_shift_px: median distance between the prior's and the corrected warp at the inliers.
    """

    warp: Tensor
    method: str
    matches: int
    inliers: int = 0
    median_shift_px: float = 0.0


def extract_features(gray: Tensor, config: SparseConfig = SparseConfig()) -> list[Features]:
    """SIFT features of every view.

    Args:
        gray: (N, H, W) gray images in [0, 1].
    """
    sift = cv2.SIFT_create(nfeatures=config.max_features, contrastThreshold=config.contrast_threshold)
    out = []
    for g in gray.detach().cpu().numpy():
        u8 = np.clip(np.round(g * 255), 0, 255).astype(np.uint8)
        kps, desc = sift.detectAndCompute(u8, None)
        pts = np.array([kp.pt for kp in kps], np.float32).reshape(-1, 2)
        out.append(Features(pts, np.zeros((0, 128), np.float32) if desc is None else desc.astype(np.float32)))
    return out


def mutual_ratio_matches(da: np.ndarray, db: np.ndarray, ratio: float) -> np.ndarray:
    """Mutual nearest neighbours of descriptors that pass the ratio test in both directions.

    Args:
        da: (P, D), db: (Q, D) descriptors.
    Returns:
        (M, 2) int64 index pairs (into da, into db).
    """
    if len(da) < 2 or len(db) < 2:
        return np.zeros((0, 2), np.int64)
    a, b = torch.from_numpy(da), torch.from_numpy(db)
    d = torch.cdist(a, b)  # (P, Q)
    ab_d, ab = d.topk(2, dim=1, largest=False)
    ba_d, ba = d.topk(2, dim=0, largest=False)
    fwd = ab_d[:, 0] < ratio * ab_d[:, 1]
    bwd = ba_d[0] < ratio * ba_d[1]
    idx = torch.arange(len(a))
    mutual = ba[0, ab[:, 0]] == idx
    keep = fwd & mutual & bwd[ab[:, 0]]
    return torch.stack([idx[keep], ab[keep, 0]], 1).numpy().astype(np.int64)


def consistent_matches(fa: Features, fb: Features, config: SparseConfig = SparseConfig()
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Sparse matches of a pair that agree with one fundamental matrix.

    Returns:
        pixels in view a (M, 2) and in view b (M, 2), float32; M = 0 when fewer than 8 survive.
    """
    empty = np.zeros((0, 2), np.float32)
    pairs = mutual_ratio_matches(fa.descriptors, fb.descriptors, config.ratio)
    if len(pairs) < 8:
        return empty, empty
    return fundamental_inliers(fa.keypoints[pairs[:, 0]], fb.keypoints[pairs[:, 1]], config.ransac_px)


def fundamental_inliers(pa: np.ndarray, pb: np.ndarray, ransac_px: float) -> tuple[np.ndarray, np.ndarray]:
    """The matches (M, 2) + (M, 2) that one fundamental matrix (OpenCV MAGSAC++) explains; empty below 8."""
    empty = np.zeros((0, 2), np.float32)
    if len(pa) < 8:
        return empty, empty
    try:
        F, mask = cv2.findFundamentalMat(pa, pb, cv2.USAC_MAGSAC, ransac_px, 0.999, 10000)
    except cv2.error as exc:  # MAGSAC asserts on degenerate samples (all matches on one plane)
        logging.getLogger(__name__).debug("fundamental matrix failed (%d matches): %s", len(pa), str(exc).strip().splitlines()[-1])
        return empty, empty
    if F is None or mask is None:
        return empty, empty
    keep = mask.ravel().astype(bool)
    return pa[keep], pb[keep]


def correct_warp(points_i: Tensor, extrinsics_k: Tensor, intrinsics_k: Tensor, prior_warp: Tensor,
                 pix_i: np.ndarray, pix_k: np.ndarray, config: SparseConfig = SparseConfig()) -> PairCorrection:
    """The initial warp i -> k corrected by sparse matches (steps 3-4 of the module docstring).

    Args:
        points_i: (H, W, 3) prior points of view i (world frame of the prior).
        extrinsics_k: (4, 4) prior world-to-camera of view k; intrinsics_k: (3, 3).
        prior_warp: (H, W, 2) the prior's warp i -> k (kept when the correction fails).
        pix_i, pix_k: (M, 2) consistent sparse matches.
    """
    h, w = prior_warp.shape[:2]
    m = len(pix_i)
    if m < config.min_matches:
        return PairCorrection(prior_warp, "prior", m)
    X = _sample_points(points_i, pix_i)
    ok = np.isfinite(X).all(1)
    if ok.sum() < config.min_matches:
        return PairCorrection(prior_warp, "prior", m)
    K = intrinsics_k.double().numpy()
    E = extrinsics_k.double().numpy()
    rvec0, _ = cv2.Rodrigues(E[:3, :3])
    tvec0 = E[:3, 3:].copy()
    found, rvec, tvec, inl = cv2.solvePnPRansac(X[ok], pix_k[ok].astype(np.float64), K, None, rvec0.copy(),
                                                tvec0.copy(), useExtrinsicGuess=True, iterationsCount=300,
                                                reprojectionError=config.pnp_px, confidence=0.999,
                                                flags=cv2.SOLVEPNP_ITERATIVE)
    if not found or inl is None or len(inl) < config.min_pnp_inliers:
        return PairCorrection(prior_warp, "prior", m, 0 if inl is None else len(inl))
    R, _ = cv2.Rodrigues(rvec)
    E_new = torch.eye(4, dtype=torch.float64)
    E_new[:3, :3] = torch.from_numpy(R)
    E_new[:3, 3] = torch.from_numpy(tvec.ravel())
    warp, _ = project(points_i.reshape(-1, 3).double(), E_new, intrinsics_k.double())
    warp = warp.reshape(h, w, 2).float()
    src, dst = pix_i[ok][inl.ravel()], pix_k[ok][inl.ravel()]
    residual = dst - _sample_field(warp, src)
    small = np.linalg.norm(residual, axis=1) < config.residual_px
    if small.sum() >= config.min_pnp_inliers:
        warp = warp + _smooth_field(src[small], residual[small], h, w, config)
    before = np.median(np.linalg.norm(pix_k[ok] - _sample_field(prior_warp, pix_i[ok]), axis=1))
    after = np.median(np.linalg.norm(pix_k[ok] - _sample_field(warp, pix_i[ok]), axis=1))
    if not after < before:  # the matches are the judge: keep the prior's warp if it fits them as well
        return PairCorrection(prior_warp, "prior", m, int(small.sum()))
    shift = np.linalg.norm(_sample_field(warp, src) - _sample_field(prior_warp, src), axis=1)
    return PairCorrection(warp, "pnp+field", m, int(small.sum()), float(np.median(shift)))


def _sample_points(points: Tensor, pix: np.ndarray) -> np.ndarray:
    """(M, 3) float64 bilinear samples of an (H, W, 3) map at (M, 2) pixels (NaN where not finite)."""
    from ggpt.matching.cycle import sample_bilinear

    v, _ = sample_bilinear(points[None].double(), torch.from_numpy(pix.astype(np.float64))[None, None])
    return v[0, 0].numpy()


def _sample_field(field: Tensor, pix: np.ndarray) -> np.ndarray:
    """(M, 2) float32 bilinear samples of an (H, W, 2) field."""
    from ggpt.matching.cycle import sample_bilinear

    v, _ = sample_bilinear(field[None].float(), torch.from_numpy(pix.astype(np.float32))[None, None])
    return v[0, 0].numpy()


def _smooth_field(pix: np.ndarray, residual: np.ndarray, h: int, w: int, config: SparseConfig) -> Tensor:
    """(H, W, 2) smoothed thin-plate interpolation of residuals (M, 2) given at pixels (M, 2)."""
    from scipy.interpolate import RBFInterpolator

    scale = float(max(h, w))
    rbf = RBFInterpolator(pix / scale, residual.astype(np.float64), kernel="thin_plate_spline",
                          smoothing=config.smoothing * len(pix) / 1000.0, degree=1)
    gx = np.arange(0, w + config.grid_step, config.grid_step, dtype=np.float64)
    gy = np.arange(0, h + config.grid_step, config.grid_step, dtype=np.float64)
    grid = np.stack(np.meshgrid(gx, gy), -1).reshape(-1, 2)
    coarse = rbf(grid / scale).reshape(len(gy), len(gx), 2).astype(np.float32)
    # node j of the coarse grid is pixel j * grid_step: align_corners maps it exactly
    size = ((len(gy) - 1) * config.grid_step + 1, (len(gx) - 1) * config.grid_step + 1)
    full = torch.nn.functional.interpolate(torch.from_numpy(coarse).permute(2, 0, 1)[None], size=size,
                                           mode="bilinear", align_corners=True)[0].permute(1, 2, 0)
    return full[:h, :w].contiguous()
