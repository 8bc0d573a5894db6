"""Robust similarity alignment of the prior X_d to the SfM cloud X_s over linked pixels.

Memory: the alignment never copies the linked pixels out of the (N, H, W, 3) maps; it draws the
``MAX_FIT_POINTS`` it fits on (the same draw as ``robust_umeyama`` on the full masked arrays) and
gathers only those, so it holds 8 L bytes for L linked pixels (the random permutation) plus the
sample, where the masked copies took 32 L. ``transform_maps`` applies a similarity one view at a
time: 12 H W bytes of temporaries instead of 36 N H W.
"""

from __future__ import annotations

import torch
from torch import Tensor

from ggpt.geometry.align import Sim3, apply_sim3, umeyama
from ggpt.types import SfMResult


MAX_FIT_POINTS = 50_000  # correspondences a robust Umeyama fit uses (a random subset beyond that)


def robust_umeyama(src: Tensor, dst: Tensor, iters: int = 5, k: float = 3.0, floor: float = 0.0,
                   max_points: int = MAX_FIT_POINTS) -> Sim3:
    """Umeyama dst ~ s R src + t refitted on inliers: residual <= max(median + k * 1.4826 MAD, floor).

    Args:
        src, dst: (P, 3) correspondences, P >= 3; at most ``max_points`` random ones are used.
    Returns:
        the similarity of the last fit.
    """
    if src.shape[0] > max_points:
        idx = _fit_sample(src.shape[0], max_points)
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


def _fit_sample(num: int, max_points: int) -> Tensor:
    """(max_points,) long: the random subset of ``num`` correspondences a fit uses (seeded, always the same)."""
    return torch.randperm(num, generator=torch.Generator().manual_seed(0))[:max_points]


def sample_linked(maps: Tensor, targets: Tensor, mask: Tensor,
                  max_points: int = MAX_FIT_POINTS) -> tuple[Tensor, Tensor]:
    """``(maps[mask], targets[mask])``, or the ``max_points`` of them that ``robust_umeyama`` would draw.

    Equal to ``robust_umeyama``'s own subsampling of the masked arrays (same rows, same order), but
    without the two masked copies: the drawn ranks are turned into pixels view by view.

    Args:
        maps, targets: (N, H, W, 3); mask: (N, H, W) bool.
    Returns:
        (P, 3) and (P, 3), P = min(L, max_points) for L linked pixels.
    """
    num = int(mask.sum())
    if num <= max_points:
        return maps[mask], targets[mask]
    n = mask.shape[0]
    flat_mask = mask.reshape(n, -1)
    per_view = flat_mask.sum(1)
    start = torch.cumsum(per_view, 0) - per_view
    rank = _fit_sample(num, max_points)
    view = torch.searchsorted(torch.cumsum(per_view, 0), rank, right=True)
    pixel = torch.empty_like(rank)
    for i in view.unique().tolist():
        sel = view == i
        pixel[sel] = flat_mask[i].nonzero()[:, 0][rank[sel] - start[i]] + i * flat_mask.shape[1]
    return maps.reshape(-1, 3)[pixel], targets.reshape(-1, 3)[pixel]


def transform_maps(sim: Sim3, maps: Tensor) -> Tensor:
    """``apply_sim3(sim, maps)`` for (N, H, W, 3) maps, one view at a time (a new tensor)."""
    out = torch.empty_like(maps)
    for i in range(maps.shape[0]):
        out[i] = apply_sim3(sim, maps[i])
    return out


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
    return robust_umeyama(*sample_linked(points, sfm.guidance, mask), iters, k, floor)
