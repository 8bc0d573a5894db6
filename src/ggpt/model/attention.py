"""Serialized patch attention (PTv3, Wu et al. 2024, sec. 3.2).

Points are sorted along a space-filling curve and the sequence of every batch
element is cut into patches of K consecutive points; attention runs inside each
patch. A sequence of n points is padded to a multiple of K without masks, as
PTv3 does: the last, short patch is filled up with the points just before it, so
it becomes the window of the last K points of the sequence. No point occurs
twice inside a patch, and a point that occurs in two patches takes its output
from the first one. Every batch element must therefore hold at least K points;
when one holds fewer, K shrinks to the smallest element's count (as in PTv3).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn


@dataclass
class PatchIndex:
    """Gather and restore indices of one serialization order at one patch size.

    Attributes:
        gather: (num_patches * K,) int64 index of the point in each padded slot.
        restore: (N,) int64 slot that holds each point's output.
        patch_size: K, the number of points per patch.
    """

    gather: Tensor
    restore: Tensor
    patch_size: int


def build_patch_index(order: Tensor, offset: Tensor, patch_size: int) -> PatchIndex:
    """Patch layout of a batch of serialized sequences.

    Args:
        order: (N,) int64 permutation that sorts the points by a code whose high
            bits are the batch index, so element b occupies sorted positions
            ``offset[b-1]:offset[b]``.
        offset: (B,) int64 cumulative point counts per batch element.
        patch_size: the largest K wanted.
    Returns:
        ``PatchIndex`` with K = min(patch_size, smallest element count).
    """
    if patch_size < 1:
        raise ValueError(f"attention: patch_size must be positive, got {patch_size}")
    device = order.device
    counts = torch.diff(offset, prepend=offset.new_zeros(1))
    k = min(patch_size, int(counts.min()))
    if k < 1:
        raise ValueError(f"attention: every batch element needs at least one point, got counts {counts.tolist()}")
    padded = (counts + k - 1) // k * k
    start = offset - counts
    pad_start = torch.cumsum(padded, 0) - padded
    element = torch.repeat_interleave(torch.arange(len(counts), device=device), padded)
    local = torch.arange(int(padded.sum()), device=device) - pad_start[element]
    local = torch.where(local < counts[element], local, local - k)
    gather = order[start[element] + local]
    point_element = torch.repeat_interleave(torch.arange(len(counts), device=device), counts)
    sorted_slot = torch.arange(order.shape[0], device=device) - start[point_element] + pad_start[point_element]
    restore = torch.empty_like(order)
    restore[order] = sorted_slot
    return PatchIndex(gather, restore, k)


class SerializedAttention(nn.Module):
    """Multi-head self-attention inside serialized patches.

    Args:
        channels: C, feature width.
        num_heads: H; C must be divisible by H.
        qkv_bias: whether the qkv projection has a bias.
        attn_drop: attention dropout probability (training only).
        proj_drop: dropout after the output projection.
    """

    def __init__(self, channels: int, num_heads: int, qkv_bias: bool = True,
                 attn_drop: float = 0.0, proj_drop: float = 0.0) -> None:
        super().__init__()
        if channels % num_heads:
            raise ValueError(f"attention: channels {channels} not divisible by num_heads {num_heads}")
        self.num_heads = num_heads
        self.attn_drop = attn_drop
        self.qkv = nn.Linear(channels, 3 * channels, bias=qkv_bias)
        self.proj = nn.Linear(channels, channels)
        self.proj_drop = nn.Dropout(proj_drop)

    def forward(self, feat: Tensor, patches: PatchIndex) -> Tensor:
        """Attend within patches.

        Args:
            feat: (N, C) point features in the original point order.
            patches: the layout from ``build_patch_index``.
        Returns:
            (N, C) attended features in the original point order.
        """
        c = feat.shape[1]
        h, k = self.num_heads, patches.patch_size
        qkv = self.qkv(feat.index_select(0, patches.gather)).view(-1, k, 3, h, c // h).permute(2, 0, 3, 1, 4)
        out = F.scaled_dot_product_attention(qkv[0], qkv[1], qkv[2],
                                             dropout_p=self.attn_drop if self.training else 0.0)
        out = out.transpose(1, 2).reshape(-1, c).index_select(0, patches.restore)
        return self.proj_drop(self.proj(out))
