"""Guidance maps: X_s projected into its observing views, rounded, averaged per pixel (Supp. C.1).

The map is the link x_{d->s} of every dense pixel of X_d to the sparse cloud: pixel (i, v, u)
is linked when some point of X_s observed in view i projects (rounded) onto it.

Memory: the observations are projected in blocks of points (one GEMM of a block's points into
every view, about 64 MB) and each block is added to the per-pixel sums at once, so besides the
inputs ``guidance_maps`` holds 17 N H W bytes (float32 sums (N H W, 3) that become the guidance
in place, float32 counts, the bool mask) plus a block: about 40 bytes per observation of the
block's points and the 64 MB GEMM. At 100 views of 518 x 388 that is 0.34 GB plus the block,
whatever the number K of observations (docs/decisions.md#guidance-memory).
Unsorted observations (not what ``run_sfm`` returns) take the K-sized path of ``link_pixels``.
"""

from __future__ import annotations

from collections.abc import Iterator

import torch
from torch import Tensor

from ggpt.types import Cameras

GEMM_FLOATS = 1 << 24  # projected coordinates per block (64 MB of float32)


def _is_sorted(obs_point: Tensor) -> bool:
    return len(obs_point) <= 1 or bool((obs_point[1:] >= obs_point[:-1]).all())


def _blocks(points: Tensor, obs_point: Tensor, obs_view: Tensor,
            cameras: Cameras) -> Iterator[tuple[int, int, Tensor, Tensor]]:
    """Rounded projections of observations sorted by point, one block of points at a time.

    Yields:
        (lo, hi, px, inside): observations lo:hi, their pixels (hi - lo, 2) long (u, v) and
        inside (hi - lo,) bool (in front of the camera and in the image).
    """
    n = len(cameras)
    Xh = torch.cat([points, torch.ones_like(points[:, :1])], dim=1)
    proj = cameras.proj.to(points.dtype).permute(2, 0, 1).reshape(4, 3 * n)
    chunk = max(1, GEMM_FLOATS // (3 * n))
    bounds = torch.searchsorted(obs_point, torch.arange(0, len(points) + chunk, chunk, device=obs_point.device))
    for c, a in enumerate(range(0, len(points), chunk)):
        lo, hi = int(bounds[c]), int(bounds[c + 1])
        if hi == lo:
            continue
        every = (Xh[a:a + chunk] @ proj).reshape(-1, n, 3)  # the block's points in every view: one GEMM
        p = every[obs_point[lo:hi] - a, obs_view[lo:hi]]
        del every
        z = p[:, 2]
        uv = p[:, :2] / torch.where(z.abs() < 1e-12, torch.full_like(z, 1e-12), z)[:, None]
        px = torch.round(uv).long()
        inside = (z > 0) & (px[:, 0] >= 0) & (px[:, 0] < cameras.width) & (px[:, 1] >= 0) \
            & (px[:, 1] < cameras.height)
        yield lo, hi, px, inside


def link_pixels(points: Tensor, obs_point: Tensor, obs_view: Tensor, cameras: Cameras) -> tuple[Tensor, Tensor]:
    """Rounded projection of each observation's point into its view.

    Args:
        points: (M, 3); obs_point: (K,) long; obs_view: (K,) long.
    Returns:
        pixels (K, 2) long (u, v) and inside (K,) bool (in front of the camera and in the image).
    """
    if not _is_sorted(obs_point):
        order = torch.argsort(obs_point)  # run_sfm's observations come sorted; others are sorted here
        px, inside = link_pixels(points, obs_point[order], obs_view[order], cameras)
        inverse = torch.empty_like(order)
        inverse[order] = torch.arange(len(order), device=order.device)
        return px[inverse], inside[inverse]
    px = torch.zeros(len(obs_point), 2, dtype=torch.long, device=points.device)
    inside = torch.zeros(len(obs_point), dtype=torch.bool, device=points.device)
    for lo, hi, p, ok in _blocks(points, obs_point, obs_view, cameras):
        px[lo:hi], inside[lo:hi] = p, ok
    return px, inside


def guidance_maps(points: Tensor, obs_point: Tensor, obs_view: Tensor, cameras: Cameras) -> tuple[Tensor, Tensor]:
    """Average of the sparse points linked to every pixel (memory: see the module docstring).

    Args:
        points: (M, 3) X_s; obs_point, obs_view: (K,) long, the observations of X_s.
        cameras: the N cameras X_s was triangulated with.
    Returns:
        guidance (N, H, W, 3) (zero where unlinked) and mask (N, H, W) bool.
    """
    n, h, w = len(cameras), cameras.height, cameras.width
    # observations outside their image go to one extra, discarded bin (no boolean indexing of K rows)
    total = torch.zeros(n * h * w + 1, 3, dtype=points.dtype, device=points.device)
    count = torch.zeros(n * h * w + 1, dtype=points.dtype, device=points.device)

    def add(lo: int, hi: int, px: Tensor, inside: Tensor) -> None:
        view = obs_view[lo:hi]
        flat = torch.where(inside, (view * h + px[:, 1]) * w + px[:, 0], n * h * w)
        total.index_add_(0, flat, points[obs_point[lo:hi]])
        count.index_add_(0, flat, torch.ones_like(flat, dtype=points.dtype))

    if _is_sorted(obs_point):
        for block in _blocks(points, obs_point, obs_view, cameras):
            add(*block)
    else:
        px, inside = link_pixels(points, obs_point, obs_view, cameras)
        step = max(1, GEMM_FLOATS // 3)
        for lo in range(0, len(obs_point), step):
            add(lo, min(lo + step, len(obs_point)), px[lo:lo + step], inside[lo:lo + step])
    total, count = total[:-1], count[:-1]
    mask = count > 0
    total /= count.clamp_min(1)[:, None]  # unlinked pixels hold 0 / 1 = 0
    return total.reshape(n, h, w, 3), mask.reshape(n, h, w)
