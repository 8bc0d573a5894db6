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


def pair_cycle_error(forward: Tensor, backward: Tensor) -> Tensor:
    """Cycle error E(u) = |T_ki(T_ik(u)) - u| of one ordered pair.

    Args:
        forward: (H, W, 2) T_ik, pixel (x, y) in view k of every pixel u of view i.
        backward: (H', W', 2) T_ki, pixel in view i of every pixel of view k.
    Returns:
        (H, W) error in pixels; inf where T_ik(u) falls outside view k or is not finite.
    """
    h, w = forward.shape[:2]
    grid = pixel_grid(h, w, device=forward.device, dtype=forward.dtype)
    returned, inside = sample_bilinear(backward[None], forward[None])
    e = (returned[0] - grid).square().sum(-1).sqrt()
    return torch.where(inside[0] & torch.isfinite(e), e, torch.full_like(e, float("inf")))


def cycle_error(warp: Tensor) -> Tensor:
    """Cycle error E[i, k, u] = |T[k, i, T[i, k, u]] - u| for all ordered pairs of dense (N, N, ...) warps.

    Args:
        warp: (N, N, H, W, 2) T[i, k, v, u] = pixel (x, y) in view k of pixel (u, v) of view i.
    Returns:
        (N, N, H, W) error in pixels; inf where T[i, k, u] falls outside view k or is not
        finite, and on the diagonal (a view is not matched to itself).
    """
    n, _, h, w, _ = warp.shape
    err = torch.full((n, n, h, w), float("inf"), dtype=warp.dtype, device=warp.device)
    for i in range(n):
        for k in range(n):
            if i != k:
                err[i, k] = pair_cycle_error(warp[i, k], warp[k, i])
    return err


def transitive_support(matches, tol_px: float = 1.5, max_views: int = 6, cycle_px: float = 4.0) -> Tensor:
    """Whether a match i -> k is confirmed through a third view: |T[j, k](T[i, j](u)) - T[i, k](u)| < tol.

    A path through j counts only where both of its legs were matched and are cycle-consistent
    (error < ``cycle_px``). For each pair the third views are the ``max_views`` ones that overlap
    most with both i and k (share of cycle-consistent pixels), which bounds the cost at
    P * max_views lookups.

    Args:
        matches: ``ggpt.types.Matches`` of P ordered pairs of N views.
    Returns:
        (P, H, W) bool; False everywhere when N < 3, and where i -> k is not cycle-consistent.
    """
    n, pairs = matches.num_views, matches.pairs
    warp, cycle_err = matches.warp, matches.cycle_error
    support = torch.zeros(cycle_err.shape, dtype=torch.bool, device=warp.device)
    if n < 3:
        return support
    consistent = cycle_err < cycle_px  # (P, H, W), 1 byte a pixel and pair
    overlap = torch.zeros(n, n)
    overlap[pairs[:, 0], pairs[:, 1]] = consistent.flatten(1).float().mean(1)
    for p, (i, k) in enumerate(pairs.tolist()):
        score = torch.minimum(overlap[i], overlap[:, k])
        score[[i, k]] = 0.0
        thirds = [j for j in torch.argsort(score, descending=True)[:max_views].tolist() if score[j] > 0]
        # only where i -> k is itself cycle-consistent can it pass the masks of the SfM stage (their
        # cycle threshold is the same 4 px), so the paths are looked up at those pixels alone
        v, u = torch.nonzero(consistent[p], as_tuple=True)
        if not thirds or len(v) == 0:
            continue
        first = matches.index[i, thirds]  # pairs (i, j) and (j, k), matched since their overlap is > 0
        second_leg = matches.index[thirds, k]
        legs = torch.cat([warp[second_leg].permute(0, 3, 1, 2),
                          torch.where(consistent[second_leg], cycle_err[second_leg], 1e3)[:, None]], dim=1)
        # T[j, k] and its cycle error looked up at T[i, j](u), all third views j in one call
        jj, vv, uu = first[:, None], v[None], u[None]  # gathered at (v, u) directly: no copies of whole maps
        at = warp[jj, vv, uu][:, None]  # (J, 1, K, 2)
        second, inside = _sample_channels_first(legs, at)  # (J, 3, 1, K), (J, 1, K)
        ok = inside[:, 0] & consistent[jj, vv, uu] & (second[:, 2, 0] < cycle_px)
        close = (second[:, :2, 0] - warp[p, v, u].T[None]).square().sum(dim=1) < tol_px * tol_px
        support[p, v, u] = (ok & close).any(dim=0)
    return support
