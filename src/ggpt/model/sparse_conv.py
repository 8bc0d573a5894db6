"""Submanifold 3x3x3 sparse convolution in plain PyTorch (the conv of PTv3's xCPE).

Outputs exist only at occupied voxels, and only occupied neighbours contribute
(Graham et al. 2018). The neighbour map is built once per level from sorted voxel
keys and ``torch.searchsorted``, and shared by every conv of the level, encoder
and decoder alike. The conv gathers the rows of all neighbour pairs at once,
multiplies each offset's block by that offset's weight, and adds the products into
the outputs in one ``index_add_``: work and memory scale with the pairs that exist
(about 9 per voxel on a surface), not with 27 per voxel.

Forward and backward are written out by hand (``_SubMConvFn``): autograd would keep the
(E, C_in) gathered rows for the backward pass and build a full-size zero gradient for
each of the 26 per-offset slices. The hand-written backward keeps only the input rows,
gathers again, and writes each offset's weight gradient and row gradients in place, so
a conv stores O(N C_in) for the backward pass. Pairs go through in runs of whole offset
groups of about N pairs (one run on a sparse level, up to ~15 on a dense coarse one), so
the transient buffers are O(N C) too, not O(E C).

Several points may share a voxel (the finest level of a dense chunk). The conv
then acts on the voxel means of the point features and gives every point the
output of its voxel; with one point per voxel it is the ordinary submanifold conv.

Offset ``k = 9 (dx + 1) + 3 (dy + 1) + (dz + 1)`` reads the voxel at
``(x + dx, y + dy, z + dz)``; weight ``[k]`` is ``conv3d`` weight ``[:, :, dx+1, dy+1, dz+1]``
transposed, with grid axes (x, y, z) as the dense axes (D, H, W).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor, nn

_COORD_BITS = 16  # per axis, after shifting by one so that x - 1 >= 0
_CENTRE = 13


def _offsets(device: torch.device) -> Tensor:
    r = torch.arange(-1, 2, device=device)
    return torch.cartesian_prod(r, r, r)  # (27, 3), k = 9 (dx+1) + 3 (dy+1) + (dz+1)


def _pack(grid: Tensor, batch: Tensor) -> Tensor:
    g = grid + 1
    return ((batch << (3 * _COORD_BITS)) | (g[..., 0] << (2 * _COORD_BITS))
            | (g[..., 1] << _COORD_BITS) | g[..., 2])


@dataclass
class NeighbourMap:
    """Submanifold neighbourhoods of one level.

    Attributes:
        num_rows: R, the rows the conv runs on: points when ``point_voxel`` is None, else voxels.
        point_voxel: (N,) int64 voxel of each point, or None when every point
            has a voxel of its own (then rows are points).
        out_rows, in_rows: (E,) int64 pairs of existing neighbours other than the
            centre, grouped by offset: row ``in_rows[e]`` is the neighbour of row ``out_rows[e]``
            at the offset whose group holds e.
        splits: 28 boundaries into ``out_rows``; offset k owns ``splits[k]:splits[k+1]``
            (empty for the centre, k = 13).
    """

    num_rows: int
    point_voxel: Tensor | None
    out_rows: Tensor
    in_rows: Tensor
    splits: list[int]


def build_neighbour_map(grid: Tensor, batch: Tensor) -> NeighbourMap:
    """Neighbour map of the occupied voxels of a batch of point sets.

    Args:
        grid: (N, 3) int64 voxel coordinates in [0, 2^16 - 2).
        batch: (N,) int64 batch index; voxels of different elements never touch.
    Returns:
        ``NeighbourMap`` over points (all voxels distinct) or voxels (shared voxels).
    """
    if grid.ndim != 2 or grid.shape[1] != 3 or grid.dtype != torch.long:
        raise ValueError(f"sparse_conv: grid must be (N, 3) int64, got {tuple(grid.shape)} {grid.dtype}")
    if grid.numel() and (grid.min() < 0 or grid.max() >= (1 << _COORD_BITS) - 2):
        raise ValueError(f"sparse_conv: grid coordinates must lie in [0, {(1 << _COORD_BITS) - 2}), "
                         f"got [{int(grid.min())}, {int(grid.max())}]")
    keys, point_voxel = torch.unique(_pack(grid, batch), return_inverse=True)
    n_vox = keys.shape[0]
    vox_first = torch.full((n_vox,), grid.shape[0], dtype=torch.long, device=grid.device)
    vox_first.scatter_reduce_(0, point_voxel, torch.arange(grid.shape[0], device=grid.device), "amin")
    vgrid, vbatch = grid[vox_first], batch[vox_first]
    # Search the 13 offsets after the centre; offset 26 - k is the reverse of offset k.
    query = _pack(vgrid[:, None, :] + _offsets(grid.device)[_CENTRE + 1:], vbatch[:, None])  # (V, 13)
    pos = torch.searchsorted(keys, query).clamp_(max=n_vox - 1)
    found = keys[pos] == query
    index = torch.full((n_vox, 27), -1, dtype=torch.long, device=grid.device)
    index[:, _CENTRE] = torch.arange(n_vox, device=grid.device)
    index[:, _CENTRE + 1:] = torch.where(found, pos, -1)
    rows, cols = found.nonzero(as_tuple=True)
    index[pos[rows, cols], _CENTRE - 1 - cols] = rows
    if n_vox == grid.shape[0]:  # one point per voxel: index points directly
        index = vox_first[index.clamp(min=0)].masked_fill_(index < 0, -1)[point_voxel]
        point_voxel = None
    exists = (index >= 0).T  # (27, R)
    exists[_CENTRE] = False  # the centre tap is a plain matmul of all rows
    offset_id, out_rows = exists.nonzero(as_tuple=True)
    in_rows = index[out_rows, offset_id]
    splits = [0] + torch.cumsum(exists.sum(1), 0).tolist()
    return NeighbourMap(index.shape[0], point_voxel, out_rows, in_rows, splits)


class _SubMConvFn(torch.autograd.Function):
    """out = rows @ W[13] + b + sum over pairs (o, i) of offset k: out[o] += rows[i] @ W[k].

    ``out_rows``/``in_rows`` are the (E,) pairs grouped by offset, ``splits`` the 28 group bounds.
    Pairs are processed in runs of whole offset groups of at most max(R, ``MIN_RUN``) pairs, so the
    transient gathered rows are about (R, C) however dense the level is.
    """

    # 4096, not 65536: below the floor every run's two transient buffers are MIN_RUN x C, and mid-sized
    # buffers that come and go fragment glibc's heap (docs/decisions.md#sparse-conv-run-floor)
    MIN_RUN = 1 << 12

    @staticmethod
    def forward(ctx, rows: Tensor, weight: Tensor, bias: Tensor | None, out_rows: Tensor, in_rows: Tensor,
                splits: list[int]) -> Tensor:
        ctx.save_for_backward(rows, weight, out_rows, in_rows)
        ctx.runs = _runs(splits, max(rows.shape[0], _SubMConvFn.MIN_RUN))
        ctx.has_bias = bias is not None
        out = rows @ weight[_CENTRE] if bias is None else torch.addmm(bias, rows, weight[_CENTRE])
        for lo, hi, groups in ctx.runs:
            gathered = rows.index_select(0, in_rows[lo:hi])
            products = gathered.new_empty(hi - lo, weight.shape[2])
            for k, a, b in groups:
                torch.mm(gathered[a - lo:b - lo], weight[k], out=products[a - lo:b - lo])
            out.index_add_(0, out_rows[lo:hi], products)
        return out

    @staticmethod
    def backward(ctx, grad_out: Tensor):
        rows, weight, out_rows, in_rows = ctx.saved_tensors
        grad_out = grad_out.contiguous()
        need_rows, need_weight, need_bias = ctx.needs_input_grad[:3]
        grad_rows = grad_out @ weight[_CENTRE].T if need_rows else None
        grad_weight = torch.zeros_like(weight) if need_weight else None
        if need_weight:
            torch.mm(rows.T, grad_out, out=grad_weight[_CENTRE])
        for lo, hi, groups in ctx.runs if (need_rows or need_weight) else []:
            grad_pairs = grad_out.index_select(0, out_rows[lo:hi])
            gathered = rows.index_select(0, in_rows[lo:hi]) if need_weight else None
            grad_gathered = grad_pairs.new_empty(hi - lo, rows.shape[1]) if need_rows else None
            for k, a, b in groups:
                if need_weight:
                    torch.mm(gathered[a - lo:b - lo].T, grad_pairs[a - lo:b - lo], out=grad_weight[k])
                if need_rows:
                    torch.mm(grad_pairs[a - lo:b - lo], weight[k].T, out=grad_gathered[a - lo:b - lo])
            if need_rows:
                grad_rows.index_add_(0, in_rows[lo:hi], grad_gathered)
        grad_bias = grad_out.sum(0) if ctx.has_bias and need_bias else None
        return grad_rows, grad_weight, grad_bias, None, None, None


def _runs(splits: list[int], budget: int) -> list[tuple[int, int, list[tuple[int, int, int]]]]:
    """Consecutive non-empty offset groups packed into runs of at most ``budget`` pairs (or one group).

    Returns:
        per run, its pair range ``lo:hi`` and its groups ``(offset k, a, b)`` with ``lo <= a < b <= hi``.
    """
    runs: list[tuple[int, int, list[tuple[int, int, int]]]] = []
    for k, (a, b) in enumerate(zip(splits[:-1], splits[1:])):
        if b == a:
            continue
        if runs and b - runs[-1][0] <= budget:
            lo, _, groups = runs[-1]
            runs[-1] = (lo, b, groups + [(k, a, b)])
        else:
            runs.append((a, b, [(k, a, b)]))
    return runs


def submanifold_conv3d(feat: Tensor, nmap: NeighbourMap, weight: Tensor, bias: Tensor | None = None) -> Tensor:
    """3x3x3 submanifold convolution.

    Args:
        feat: (N, C_in) point features.
        nmap: the level's ``NeighbourMap``.
        weight: (27, C_in, C_out), one matrix per offset.
        bias: (C_out,) or None.
    Returns:
        (N, C_out) output at every point.
    """
    if weight.shape[0] != 27 or weight.shape[1] != feat.shape[1]:
        raise ValueError(f"sparse_conv: weight must be (27, {feat.shape[1]}, C_out), got {tuple(weight.shape)}")
    if nmap.point_voxel is None:
        rows = feat
    else:
        count = torch.bincount(nmap.point_voxel, minlength=nmap.num_rows).to(feat.dtype)
        rows = feat.new_zeros(nmap.num_rows, feat.shape[1]).index_add_(0, nmap.point_voxel, feat) / count[:, None]
    device = feat.device.type
    if torch.is_autocast_enabled(device):  # the hand-written backward multiplies in one dtype: autocast's
        dtype = torch.get_autocast_dtype(device)
        rows, weight, bias = rows.to(dtype), weight.to(dtype), None if bias is None else bias.to(dtype)
    with torch.autocast(device, enabled=False):
        out = _SubMConvFn.apply(rows.contiguous(), weight.contiguous(), bias, nmap.out_rows, nmap.in_rows,
                                nmap.splits)
    return out if nmap.point_voxel is None else out.index_select(0, nmap.point_voxel)


class SubMConv3d(nn.Module):
    """Module wrapper of ``submanifold_conv3d`` with a (27, C_in, C_out) weight.

    Args:
        in_channels: C_in.
        out_channels: C_out.
        bias: whether to add a learnable bias.
    """

    def __init__(self, in_channels: int, out_channels: int, bias: bool = True) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.empty(27, in_channels, out_channels))
        self.bias = nn.Parameter(torch.zeros(out_channels)) if bias else None
        bound = 1.0 / math.sqrt(27 * in_channels)  # the fan-in bound nn.Conv3d uses
        nn.init.uniform_(self.weight, -bound, bound)
        if self.bias is not None:
            nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, feat: Tensor, nmap: NeighbourMap) -> Tensor:
        """Args: feat (N, C_in); nmap the level's map. Returns (N, C_out)."""
        return submanifold_conv3d(feat, nmap, self.weight, self.bias)
