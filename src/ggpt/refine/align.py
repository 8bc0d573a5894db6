"""Robust similarity alignment of the prior X_d to the SfM cloud X_s over linked pixels."""

from __future__ import annotations

import torch
from torch import Tensor

from ggpt.geometry.align import Sim3, apply_sim3, umeyama
from ggpt.types import SfMResult


def robust_umeyama(src: Tensor, dst: Tensor, iters: int = 5, k: float = 3.0, floor: float = 0.0,
                   max_points: int = 50_000) -> Sim3:
    """Umeyama dst ~ s R src + t refitted on inliers: residual <= max(median + k * 1.4826 MAD, floor).

    Args:
        src, dst: (P, 3) correspondences, P >= 3; at most ``max_points`` random ones are used.
    Returns:
        the similarity of the last fit.
    """
    if src.shape[0] > max_points:
        g = torch.Generator().manual_seed(0)
        idx = torch.randperm(src.shape[0], generator=g)[:max_points]
        src, dst = src[idx], dst[idx]
    inl = torch.ones(src.shape[0], dtype=torch.bool)
    sim = umeyama(src, dst)
    for _ in range(iters):
        err = (apply_sim3(sim, src) - dst).norm(dim=-1)
        new = err <= max(float(err.median()) + k * 1.4826 * float(_mad(err)), floor)
        if int(new.sum()) < 3 or bool((new == inl).all()):
            break
        inl = new
        sim = umeyama(src[inl], dst[inl])
    return sim


def _mad(e: Tensor) -> Tensor:
    return (e - e.median()).abs().median()


def align_prior_to_sfm(points: Tensor, sfm: SfMResult, iters: int = 5, k: float = 3.0, floor: float = 0.0) -> Sim3:
    """The trimmed-Umeyama similarity that maps prior point maps (N, H, W, 3) onto their links x_{d->s}.

    Raises:
        ValueError if fewer than 3 pixels are linked.
    """
    mask = sfm.guidance_mask
    if points.shape[:3] != mask.shape:
        raise ValueError(f"align_prior_to_sfm: point maps {tuple(points.shape)} do not match the guidance mask "
                         f"{tuple(mask.shape)}")
    if int(mask.sum()) < 3:
        raise ValueError(f"align_prior_to_sfm: {int(mask.sum())} linked pixels; need at least 3 to align the prior")
    return robust_umeyama(points[mask], sfm.guidance[mask], iters, k, floor)
