"""Bring a learned matcher's output (normalised coordinates, its own resolution) to working pixels."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from ggpt.geometry.camera import pixel_grid


def normalized_to_pixels(coords: Tensor, width: int, height: int) -> Tensor:
    """(..., 2) coordinates in [-1, 1] (pixel-area convention) to pixels: x = (w + 1) / 2 * W - 0.5."""
    scale = torch.tensor([width, height], dtype=coords.dtype, device=coords.device)
    return (coords + 1.0) / 2.0 * scale - 0.5


def resize_field(field: Tensor, height: int, width: int) -> Tensor:
    """Bilinearly resample an (h, w, C) per-pixel field to (height, width, C), pixel centres aligned."""
    if tuple(field.shape[:2]) == (height, width):
        return field
    out = F.interpolate(field.permute(2, 0, 1)[None].float(), size=(height, width), mode="bilinear",
                        align_corners=False)
    return out[0].permute(1, 2, 0)


def resize_warp(warp: Tensor, height: int, width: int) -> Tensor:
    """Resample an (h, w, 2) warp (values already in target pixels) to a (height, width) source grid.

    The displacement from each source pixel, not the position, is interpolated, so a shift stays
    exact up to the border (interpolation clamps there).
    """
    h, w = warp.shape[:2]
    if (h, w) == (height, width):
        return warp
    sx, sy = width / w, height / h
    src = pixel_grid(h, w, dtype=warp.dtype) * torch.tensor([sx, sy]) + torch.tensor([sx, sy]) / 2 - 0.5
    return pixel_grid(height, width, dtype=warp.dtype) + resize_field(warp - src, height, width)
