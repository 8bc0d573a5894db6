"""Grid pooling and unpooling between levels (PTv3's down- and up-sampling).

Pooling with stride s merges the points of each (batch, grid // s) cell into one
coarse point: features are projected, then reduced over the cell (max, as PTv3,
or mean), normalised and activated. Unpooling gives every fine point the
projected feature of its cell plus a projection of its own encoder feature (the
skip connection). Coarse points are sorted by (batch, x, y, z) of their cell, so
their sequence does not depend on the order of the fine points.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

_COORD_BITS = 16


@dataclass
class GridPooling:
    """Which coarse cell each fine point falls into.

    Attributes:
        cluster: (N,) int64 coarse point of each fine point.
        grid: (M, 3) int64 coarse cell coordinates (fine grid // stride).
        batch: (M,) int64 batch index of each coarse point.
    """

    cluster: Tensor
    grid: Tensor
    batch: Tensor

    @property
    def num_coarse(self) -> int:
        return self.grid.shape[0]


def grid_pool(grid: Tensor, batch: Tensor, stride: int = 2) -> GridPooling:
    """Group points by their coarse cell.

    Args:
        grid: (N, 3) int64 fine cell coordinates in [0, 2^16).
        batch: (N,) int64 batch index.
        stride: cell size ratio between levels.
    Returns:
        ``GridPooling``; coarse points sorted by (batch, x, y, z).
    """
    if grid.ndim != 2 or grid.shape[1] != 3 or grid.dtype != torch.long:
        raise ValueError(f"pooling: grid must be (N, 3) int64, got {tuple(grid.shape)} {grid.dtype}")
    coarse = torch.div(grid, stride, rounding_mode="floor")
    key = ((batch << (3 * _COORD_BITS)) | (coarse[:, 0] << (2 * _COORD_BITS))
           | (coarse[:, 1] << _COORD_BITS) | coarse[:, 2])
    ukey, cluster = torch.unique(key, return_inverse=True)
    mask = (1 << _COORD_BITS) - 1
    cgrid = torch.stack([(ukey >> (2 * _COORD_BITS)) & mask, (ukey >> _COORD_BITS) & mask, ukey & mask], dim=1)
    return GridPooling(cluster, cgrid, ukey >> (3 * _COORD_BITS))


def segment_reduce(values: Tensor, segment: Tensor, num_segments: int, reduce: str = "max") -> Tensor:
    """Reduce rows that share a segment id.

    Args:
        values: (N, C) rows.
        segment: (N,) int64 segment of each row; every segment in [0, num_segments) non-empty.
        num_segments: M.
        reduce: "max" or "mean".
    Returns:
        (M, C) reduced rows.
    """
    if reduce not in ("max", "mean"):
        raise ValueError(f"pooling: reduce must be 'max' or 'mean', got {reduce!r}")
    name = "amax" if reduce == "max" else "mean"
    out = values.new_zeros(num_segments, values.shape[1])
    return out.scatter_reduce_(0, segment[:, None].expand_as(values), values, name, include_self=False)


class GridPool(nn.Module):
    """Linear -> segment reduce over the coarse cell -> BatchNorm -> GELU.

    Args:
        in_channels: fine feature width.
        out_channels: coarse feature width.
        reduce: "max" (PTv3 default) or "mean".
    """

    def __init__(self, in_channels: int, out_channels: int, reduce: str = "max") -> None:
        super().__init__()
        self.reduce = reduce
        self.proj = nn.Linear(in_channels, out_channels)
        self.norm = nn.BatchNorm1d(out_channels)
        self.act = nn.GELU()

    def forward(self, feat: Tensor, pooling: GridPooling) -> Tensor:
        """Args: feat (N, C_in) fine features. Returns (M, C_out) coarse features."""
        pooled = segment_reduce(self.proj(feat), pooling.cluster, pooling.num_coarse, self.reduce)
        return self.act(self.norm(pooled))


class GridUnpool(nn.Module):
    """Fine feature = proj(coarse feature of its cell) + proj_skip(its encoder feature).

    Each projection is Linear -> BatchNorm -> GELU, as in PTv3.

    Args:
        in_channels: coarse feature width.
        skip_channels: width of the fine level's encoder feature.
        out_channels: fine feature width.
    """

    def __init__(self, in_channels: int, skip_channels: int, out_channels: int) -> None:
        super().__init__()
        self.proj = nn.Sequential(nn.Linear(in_channels, out_channels), nn.BatchNorm1d(out_channels), nn.GELU())
        self.proj_skip = nn.Sequential(nn.Linear(skip_channels, out_channels), nn.BatchNorm1d(out_channels),
                                       nn.GELU())

    def forward(self, coarse_feat: Tensor, skip_feat: Tensor, cluster: Tensor) -> Tensor:
        """Args: coarse_feat (M, C_in); skip_feat (N, C_skip); cluster (N,). Returns (N, C_out)."""
        return self.proj(coarse_feat).index_select(0, cluster) + self.proj_skip(skip_feat)
