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
    Xh = torch.cat([points, torch.ones_like(points[:, :1])], dim=1)
    proj = cameras.proj.to(points.dtype)
    p = torch.empty(len(obs_point), 3, dtype=points.dtype, device=points.device)
    for i in range(len(cameras)):  # a loop over views (few); one GEMM each
        sel = torch.nonzero(obs_view == i)[:, 0]
        p[sel] = Xh[obs_point[sel]] @ proj[i].T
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
    flat = (obs_view * h + px[:, 1]) * w + px[:, 0]
    flat, pts = flat[inside], points[obs_point[inside]]
    total = torch.zeros(n * h * w, 3, dtype=points.dtype, device=points.device).index_add_(0, flat, pts)
    count = torch.zeros(n * h * w, dtype=points.dtype, device=points.device).index_add_(
        0, flat, torch.ones_like(flat, dtype=points.dtype))
    mask = count > 0
    guidance = torch.where(mask[:, None], total / count.clamp_min(1)[:, None], torch.zeros_like(total))
    return guidance.reshape(n, h, w, 3), mask.reshape(n, h, w)
