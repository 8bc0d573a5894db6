"""Edge-aware upsampling of per-pixel fields computed on a pixel sub-grid."""

from __future__ import annotations

import torch
from torch import Tensor


def joint_bilateral_upsample(values: Tensor, coarse_points: Tensor, points: Tensor, stride: int,
                             sigma: float) -> Tensor:
    """Upsample a field sampled every ``stride`` pixels, weighting the 4 coarse neighbours by 3D proximity.

    Args:
        values: (h, w, C) field at pixels (stride * j, stride * i).
        coarse_points: (h, w, 3) the 3D points at those pixels.
        points: (H, W, 3) the 3D points of every pixel, h = ceil(H / stride).
        sigma: Gaussian σ of the 3D range weight.
    Returns:
        (H, W, C): bilinear in the image times exp(-|x - x_j|^2 / 2σ^2), renormalised; pure bilinear
        where every neighbour is far in 3D. Coarse pixels themselves keep their value exactly.
    """
    if stride == 1:
        return values
    H, W, _ = points.shape
    hc, wc, C = values.shape
    y = torch.arange(H, dtype=torch.float32) / stride
    x = torch.arange(W, dtype=torch.float32) / stride
    y0 = y.floor().long().clamp(max=hc - 1)
    x0 = x.floor().long().clamp(max=wc - 1)
    fy = (y - y0.float())[:, None]
    fx = (x - x0.float())[None, :]
    y1 = (y0 + 1).clamp(max=hc - 1)
    x1 = (x0 + 1).clamp(max=wc - 1)
    table = torch.cat([values, coarse_points], dim=-1).reshape(hc * wc, C + 3)
    num = torch.zeros(H, W, C)
    den = torch.zeros(H, W, 1)
    for yy, xx, wb in ((y0, x0, (1 - fy) * (1 - fx)), (y0, x1, (1 - fy) * fx),
                       (y1, x0, fy * (1 - fx)), (y1, x1, fy * fx)):
        nb = table[(yy[:, None] * wc + xx[None, :]).reshape(-1)].reshape(H, W, C + 3)
        d2 = (points - nb[..., C:]).pow(2).sum(-1, keepdim=True)
        wgt = wb[..., None] * (torch.exp(d2 * (-0.5 / sigma ** 2)) + 1e-6)
        num += wgt * nb[..., :C]
        den += wgt
    return num / den
