"""Bilinear lookup in warp fields and the cycle-consistency error of eq. (3)."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from ggpt.geometry.camera import pixel_grid


def sample_bilinear(field: Tensor, pixels: Tensor) -> tuple[Tensor, Tensor]:
    """Bilinearly look up per-pixel fields at continuous pixel positions.

    Args:
        field: (B, H, W, C) values on the pixel grid (pixel centres at integer (x, y)).
        pixels: (B, h, w, 2) positions (x, y) in the pixels of ``field``.
    Returns:
        values (B, h, w, C), and inside (B, h, w) bool: the position lies in
        [0, W - 1] x [0, H - 1], where all four neighbours exist.
    """
    values, inside = _sample_channels_first(field.permute(0, 3, 1, 2), pixels)
    return values.permute(0, 2, 3, 1), inside


def _sample_channels_first(field: Tensor, pixels: Tensor) -> tuple[Tensor, Tensor]:
    """``sample_bilinear`` for a (B, C, H, W) field; returns values (B, C, h, w) and inside (B, h, w)."""
    h, w = field.shape[-2:]
    x, y = pixels[..., 0], pixels[..., 1]
    inside = (x >= 0) & (x <= w - 1) & (y >= 0) & (y <= h - 1)
    scale = torch.tensor([2.0 / max(w - 1, 1), 2.0 / max(h - 1, 1)], dtype=pixels.dtype, device=pixels.device)
    grid = torch.nan_to_num(pixels * scale - 1.0, nan=-2.0, posinf=-2.0, neginf=-2.0)
    out = F.grid_sample(field.contiguous(), grid, mode="bilinear", padding_mode="border", align_corners=True)
    return out, inside


def cycle_error(warp: Tensor) -> Tensor:
    """Cycle error E[i, k, u] = |T[k, i, T[i, k, u]] - u| for all ordered pairs at once.

    Args:
        warp: (N, N, H, W, 2) T[i, k, v, u] = pixel (x, y) in view k of pixel (u, v) of view i.
    Returns:
        (N, N, H, W) error in pixels; inf where T[i, k, u] falls outside view k or is not
        finite, and on the diagonal (a view is not matched to itself).
    """
    n, _, h, w, _ = warp.shape
    grid = pixel_grid(h, w, device=warp.device, dtype=warp.dtype).permute(2, 0, 1)
    err = torch.empty(n, n, h, w, dtype=warp.dtype, device=warp.device)
    for i in range(n):  # one source view at a time keeps memory at O(N H W)
        back = warp[:, i].permute(0, 3, 1, 2)  # T[k, i], channels first
        returned, inside = _sample_channels_first(back, warp[i])  # T[k, i] looked up at T[i, k, u]
        e = (returned - grid).square().sum(dim=1).sqrt()
        err[i] = torch.where(inside & torch.isfinite(e), e, torch.full_like(e, float("inf")))
    err[torch.arange(n), torch.arange(n)] = float("inf")
    return err


def transitive_support(warp: Tensor, cycle_err: Tensor, tol_px: float = 1.5, max_views: int = 6,
                       cycle_px: float = 4.0) -> Tensor:
    """Whether a match i -> k is confirmed through a third view: |T[j, k](T[i, j](u)) - T[i, k](u)| < tol.

    A path through j counts only where both of its legs are cycle-consistent (error < ``cycle_px``).
    For each pair the third views are the ``max_views`` ones that overlap most with both i and k
    (share of cycle-consistent pixels), which bounds the cost at N^2 * max_views lookups.

    Args:
        warp: (N, N, H, W, 2) warps T.
        cycle_err: (N, N, H, W) cycle errors E (inf where there is no match).
    Returns:
        (N, N, H, W) bool; False on the diagonal and everywhere when N < 3.
    """
    n, _, h, w, _ = warp.shape
    support = torch.zeros(n, n, h, w, dtype=torch.bool, device=warp.device)
    if n < 3:
        return support
    consistent = cycle_err < cycle_px
    overlap = consistent.float().mean(dim=(2, 3))  # (N, N)
    # channels-first legs (x, y, cycle error) of every pair, built once
    legs = torch.cat([warp.permute(0, 1, 4, 2, 3),
                      torch.where(consistent, cycle_err, torch.full_like(cycle_err, 1e3))[:, :, None]], dim=2)
    for i in range(n):
        for k in range(n):
            if i == k:
                continue
            score = torch.minimum(overlap[i], overlap[:, k])
            score[[i, k]] = 0.0
            thirds = [j for j in torch.argsort(score, descending=True)[:max_views].tolist() if score[j] > 0]
            if not thirds:
                continue
            # T[j, k] and its cycle error looked up at T[i, j](u), all third views j in one call
            second, inside = _sample_channels_first(legs[thirds, k], warp[i, thirds])  # (J, 3, H, W), (J, H, W)
            ok = inside & consistent[i, thirds] & (second[:, 2] < cycle_px)
            close = (second[:, :2] - legs[i, k, None, :2]).square().sum(dim=1) < tol_px * tol_px
            support[i, k] = (ok & close).any(dim=0)
    return support
