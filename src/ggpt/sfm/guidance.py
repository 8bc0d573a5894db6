"""Guidance maps: X_s projected into its observing views, rounded, averaged per pixel (Supp. C.1).

The map is the link x_{d->s} of every dense pixel of X_d to the sparse cloud: pixel (i, v, u)
is linked when some point of X_s observed in view i projects (rounded) onto it.
"""

from __future__ import annotations

import torch
from torch import Tensor

from ggpt.types import Cameras


def link_pixels(points: Tensor, obs_point: Tensor, obs_view: Tensor, cameras: Cameras) -> tuple[Tensor, Tensor]:
    """Rounded projection of each observation's point into its view.

    Args:
        points: (M, 3); obs_point: (K,) long; obs_view: (K,) long.
    Returns:
        pixels (K, 2) long (u, v) and inside (K,) bool (in front of the camera and in the image).
    """
    n = len(cameras)
    if len(obs_point) > 1 and not bool((obs_point[1:] >= obs_point[:-1]).all()):
        order = torch.argsort(obs_point)  # run_sfm's observations come sorted; others are sorted here
        px, inside = link_pixels(points, obs_point[order], obs_view[order], cameras)
        inverse = torch.empty_like(order)
        inverse[order] = torch.arange(len(order), device=order.device)
        return px[inverse], inside[inverse]
    Xh = torch.cat([points, torch.ones_like(points[:, :1])], dim=1)
    proj = cameras.proj.to(points.dtype).permute(2, 0, 1).reshape(4, 3 * n)
    p = torch.empty(len(obs_point), 3, dtype=points.dtype, device=points.device)
    chunk = max(1, (1 << 24) // (3 * n))  # points per GEMM: ~64 MB of projections at a time
    bounds = torch.searchsorted(obs_point, torch.arange(0, len(points) + chunk, chunk, device=obs_point.device))
    for c, a in enumerate(range(0, len(points), chunk)):
        lo, hi = int(bounds[c]), int(bounds[c + 1])
        every = (Xh[a:a + chunk] @ proj).reshape(-1, n, 3)  # the chunk's points in every view: one GEMM
        p[lo:hi] = every[obs_point[lo:hi] - a, obs_view[lo:hi]]
    z = p[:, 2]
    uv = p[:, :2] / torch.where(z.abs() < 1e-12, torch.full_like(z, 1e-12), z)[:, None]
    px = torch.round(uv).long()
    inside = (z > 0) & (px[:, 0] >= 0) & (px[:, 0] < cameras.width) & (px[:, 1] >= 0) & (px[:, 1] < cameras.height)
    return px, inside


def guidance_maps(points: Tensor, obs_point: Tensor, obs_view: Tensor, cameras: Cameras) -> tuple[Tensor, Tensor]:
    """Average of the sparse points linked to every pixel.

    Args:
        points: (M, 3) X_s; obs_point, obs_view: (K,) long, the observations of X_s.
        cameras: the N cameras X_s was triangulated with.
    Returns:
        guidance (N, H, W, 3) (zero where unlinked) and mask (N, H, W) bool.
    """
    n, h, w = len(cameras), cameras.height, cameras.width
    px, inside = link_pixels(points, obs_point, obs_view, cameras)
    # observations outside their image go to one extra, discarded bin (no boolean indexing of K rows)
    flat = torch.where(inside, (obs_view * h + px[:, 1]) * w + px[:, 0], n * h * w)
    total = torch.zeros(n * h * w + 1, 3, dtype=points.dtype, device=points.device).index_add_(
        0, flat, points[obs_point])[:-1]
    count = torch.zeros(n * h * w + 1, dtype=points.dtype, device=points.device).index_add_(
        0, flat, torch.ones_like(flat, dtype=points.dtype))[:-1]
    mask = count > 0
    guidance = torch.where(mask[:, None], total / count.clamp_min(1)[:, None], torch.zeros_like(total))
    return guidance.reshape(n, h, w, 3), mask.reshape(n, h, w)
