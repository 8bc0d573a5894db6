"""Point Transformer V3 encoder-decoder (Wu et al. 2024), as GGPT uses it (supp. C.2).

Data walk::

    (P, 3) coords in [0, 1]^3, (P, C_in) features, (B,) offsets
      -> voxelise at ``grid_size`` -> MLP stem
      -> encoder: stage 0 blocks; stage s > 0: grid pool (stride 2) then blocks
      -> decoder, coarse to fine: grid unpool (with skip) then blocks
      -> (P, C_out) features in the input order

A block is pre-norm: xCPE (submanifold 3x3x3 conv -> Linear -> LayerNorm, residual),
LayerNorm -> serialized patch attention -> DropPath residual, LayerNorm -> MLP ->
DropPath residual. Block i of a stage attends along serialization order i mod 4;
the four orders are shuffled once per forward pass in training.

Activation checkpointing (on by default, ``PTv3(..., activation_checkpointing=True)``): in
training with gradients enabled the stem, every pooling, unpooling and block (all but its
conv, whose backward needs only the block's input) keeps only its inputs for the backward pass
and runs its forward again there (``torch.utils.checkpoint``,
non-reentrant; the random state is preserved so DropPath draws the same rows, and BatchNorm's
running statistics are put back after the second run so they are updated once). Eval and
``torch.no_grad()`` run everything directly. Outputs, gradients and running statistics are
those of the plain forward pass.

Differences from Pointcept's PTv3: the stem is an MLP (Linear -> BatchNorm ->
GELU), as GGPT's supplementary states, not a 5x5x5 sparse conv; no spconv,
torch-scatter or flash-attn, every op is plain PyTorch; coarse levels are
re-serialized from their grid coordinates instead of shifting the fine codes
(the same sequence for z-order and Hilbert, see ``serialization``); several points
may share a finest-level voxel (their conv input is the voxel mean, see
``sparse_conv``). Points are sorted along the curves at 2^16 / ``grid_size`` times
the grid resolution, so points that share a voxel have a sequence that does not
depend on the input order: in eval mode the output is invariant to permuting the
points of a chunk.

Parameter count of ``base`` (the paper's numbers, stem fed by the 67-d GGPT
embedding): 47.65 M for the backbone, 47.76 M for the whole ``GGPTNet``, against the
paper's 53 M. The same code with Pointcept's ScanNet configuration counts 46.1 M,
PTv3's published 46.2 M, so the blocks match PTv3's; the 5.3 M gap is two 256-channel
blocks (2.63 M each; encoder depths (2, 2, 2, 8, 2) give 53.0 M). The paper gives no
detail to pin it down; we keep its stated depths. Breakdown in ``model/README.md``.
"""

from __future__ import annotations

from contextlib import contextmanager, nullcontext
from dataclasses import dataclass, field, replace
from typing import Callable, Iterator

import torch
from torch import Tensor, nn
from torch.utils.checkpoint import checkpoint

from ggpt.model.attention import PatchIndex, SerializedAttention, build_patch_index
from ggpt.model.pooling import GridPool, GridUnpool, grid_pool, segment_reduce
from ggpt.model.serialization import MAX_DEPTH, ORDERS, serialize, shuffle_orders
from ggpt.model.sparse_conv import NeighbourMap, SubMConv3d, build_neighbour_map
from ggpt.types import ValidationError


@dataclass
class PTv3Config:
    """PTv3 hyper-parameters; defaults are GGPT's (supp. C.2). Decoder tuples run coarse -> fine."""

    grid_size: int = 384  # voxels per unit-cube side at the finest level
    stride: int = 2  # grid-pooling stride between levels
    enc_depths: tuple[int, ...] = (2, 2, 2, 6, 2)
    enc_channels: tuple[int, ...] = (64, 96, 128, 256, 512)
    enc_heads: tuple[int, ...] = (4, 6, 8, 16, 32)
    dec_depths: tuple[int, ...] = (2, 2, 2, 2)
    dec_channels: tuple[int, ...] = (256, 128, 96, 96)  # V = 96 output features
    dec_heads: tuple[int, ...] = (16, 8, 6, 6)
    patch_size: int = 1024  # K, points per attention patch
    mlp_ratio: float = 4.0
    qkv_bias: bool = True
    drop_path: float = 0.3  # PTv3 default; linear in depth
    orders: tuple[str, ...] = ORDERS
    shuffle_orders: bool = True
    pool_reduce: str = "max"

    def __post_init__(self) -> None:
        for name in ("enc_depths", "enc_channels", "enc_heads", "dec_depths", "dec_channels", "dec_heads", "orders"):
            setattr(self, name, tuple(getattr(self, name)))
        n = len(self.enc_depths)
        if not (len(self.enc_channels) == len(self.enc_heads) == n
                and len(self.dec_depths) == len(self.dec_channels) == len(self.dec_heads) == n - 1):
            raise ValueError(f"PTv3Config: expected {n} encoder and {n - 1} decoder entries in every tuple, got {self}")
        if not 2 <= self.grid_size <= 1 << MAX_DEPTH:
            raise ValueError(f"PTv3Config: grid_size must be in [2, {1 << MAX_DEPTH}], got {self.grid_size}")
        if any(o not in ORDERS for o in self.orders) or not self.orders:
            raise ValueError(f"PTv3Config: orders must be a non-empty subset of {ORDERS}, got {self.orders}")

    @property
    def out_channels(self) -> int:
        return self.dec_channels[-1]


PTV3_CONFIGS: dict[str, PTv3Config] = {
    "base": PTv3Config(),
    "tiny": PTv3Config(enc_depths=(1, 1, 1, 2, 1), enc_channels=(32, 48, 64, 128, 192), enc_heads=(2, 3, 4, 8, 12),
                       dec_depths=(1, 1, 1, 1), dec_channels=(128, 64, 48, 48), dec_heads=(8, 4, 3, 3),
                       patch_size=128, drop_path=0.0),
}


def ptv3_config(name: str) -> PTv3Config:
    """A copy of a registered configuration ("base", "tiny")."""
    if name not in PTV3_CONFIGS:
        raise KeyError(f"unknown PTv3 config {name!r}; known: {sorted(PTV3_CONFIGS)}")
    return replace(PTV3_CONFIGS[name])


@dataclass
class Point:
    """One level of the point hierarchy and its features.

    Attributes:
        coord: (P, 3) float positions (input coords; cell means at coarser levels).
        grid: (P, 3) int64 voxel coordinates at this level.
        batch: (P,) int64 batch element of each point, non-decreasing.
        offset: (B,) int64 cumulative point counts per element.
        feat: (P, C) features.
        orders: the forward pass's serialization orders, in the sequence blocks use them.
        order: (S, P) int64; ``order[s]`` sorts the points along ``orders[s]``.
        neighbours: the submanifold neighbour map, shared by all convs of the level.
        patches: cache of attention layouts keyed by (order index, patch size).
    """

    coord: Tensor
    grid: Tensor
    batch: Tensor
    offset: Tensor
    feat: Tensor
    orders: tuple[str, ...]
    order: Tensor
    neighbours: NeighbourMap
    patches: dict[tuple[int, int], PatchIndex] = field(default_factory=dict, repr=False)

    def with_feat(self, feat: Tensor) -> Point:
        """The same level (caches shared) with new (P, C') features."""
        return replace(self, feat=feat)

    def patch_index(self, order_index: int, patch_size: int) -> PatchIndex:
        """Attention layout along order ``order_index mod S``, built once per level."""
        key = (order_index % len(self.orders), patch_size)
        if key not in self.patches:
            self.patches[key] = build_patch_index(self.order[key[0]], self.offset, patch_size)
        return self.patches[key]


def make_point(coord: Tensor, grid: Tensor, batch: Tensor, offset: Tensor, feat: Tensor,
               orders: tuple[str, ...], serial_grid: Tensor | None = None) -> Point:
    """Serialize a level and build its neighbour map.

    Args:
        coord: (P, 3) positions.
        grid: (P, 3) int64 voxel coordinates.
        batch: (P,) int64 batch index.
        offset: (B,) int64 cumulative counts.
        feat: (P, C) features.
        orders: serialization orders, in the sequence blocks use them.
        serial_grid: (P, 3) int64 finer cells (< 2^16) to sort by; ``grid`` when None.
    Returns:
        ``Point``.
    """
    serial = serialize(grid if serial_grid is None else serial_grid, batch, orders)
    return Point(coord, grid, batch, offset, feat, serial.orders, serial.order, build_neighbour_map(grid, batch))


def voxelize(coord: Tensor, grid_size: int) -> tuple[Tensor, Tensor]:
    """Voxel cells of unit-cube points, and finer cells that refine them for sorting.

    Args:
        coord: (P, 3) positions in [0, 1]^3 (values outside are clamped).
        grid_size: voxels per side.
    Returns:
        grid: (P, 3) int64 in [0, grid_size).
        fine: (P, 3) int64 in [0, 2^16) with ``fine >> extra == grid``.
    """
    extra = MAX_DEPTH - (grid_size - 1).bit_length()
    scale = grid_size << extra
    fine = (coord.clamp(0.0, 1.0).float() * scale).long().clamp_(0, scale - 1)  # float32: MPS has no float64
    return fine >> extra, fine


@contextmanager
def _buffers_restored(module: nn.Module) -> Iterator[None]:
    """Put ``module``'s buffers (BatchNorm running statistics) back as they were on exit."""
    saved = [(b, b.clone()) for b in module.buffers()]
    try:
        yield
    finally:
        with torch.no_grad():
            for b, value in saved:
                b.copy_(value)


def maybe_checkpoint(enabled: bool, module: nn.Module, fn: Callable[..., Tensor], *args) -> Tensor:
    """``fn(*args)``, recomputed in the backward pass when ``enabled`` and ``module`` trains with gradients.

    Args:
        enabled: the caller's activation-checkpointing switch.
        module: the module ``fn`` runs; its training flag decides, and its buffers are restored after
            the recomputation so that BatchNorm statistics move once per forward pass.
        fn: a function of ``args`` returning one tensor.
    """
    if not (enabled and module.training and torch.is_grad_enabled()):
        return fn(*args)
    return checkpoint(fn, *args, use_reentrant=False,
                      context_fn=lambda: (nullcontext(), _buffers_restored(module)))


class DropPath(nn.Module):
    """Stochastic depth per point (PTv3 applies timm's DropPath to (N, C) point features)."""

    def __init__(self, p: float = 0.0) -> None:
        super().__init__()
        self.p = p

    def forward(self, x: Tensor) -> Tensor:
        """Args: x (N, C). Returns x with rows zeroed with probability p, scaled by 1 / (1 - p)."""
        if not self.training or self.p == 0.0:
            return x
        keep = x.new_empty(x.shape[0], 1).bernoulli_(1.0 - self.p)
        return x * keep / (1.0 - self.p)


class Block(nn.Module):
    """Pre-norm PTv3 block: xCPE, attention and MLP, each residual.

    Args:
        channels: C.
        num_heads: attention heads.
        order_index: which serialization order this block attends along.
        patch_size: K.
        mlp_ratio: MLP hidden width / C.
        qkv_bias: bias of the qkv projection.
        drop_path: stochastic depth probability.
    """

    def __init__(self, channels: int, num_heads: int, order_index: int, patch_size: int,
                 mlp_ratio: float = 4.0, qkv_bias: bool = True, drop_path: float = 0.0) -> None:
        super().__init__()
        self.order_index = order_index
        self.patch_size = patch_size
        self.cpe_conv = SubMConv3d(channels, channels)
        self.cpe_linear = nn.Linear(channels, channels)
        self.cpe_norm = nn.LayerNorm(channels)
        self.norm1 = nn.LayerNorm(channels)
        self.attn = SerializedAttention(channels, num_heads, qkv_bias=qkv_bias)
        self.norm2 = nn.LayerNorm(channels)
        hidden = int(channels * mlp_ratio)
        self.mlp = nn.Sequential(nn.Linear(channels, hidden), nn.GELU(), nn.Linear(hidden, channels))
        self.drop_path = DropPath(drop_path)

    def forward(self, point: Point, activation_checkpointing: bool = False) -> Point:
        """Args: point with (P, C) features; whether to recompute the block in the backward pass
        (only in effect when training with gradients). Returns the level with new (P, C) features."""
        patches = point.patch_index(self.order_index, self.patch_size)
        # The conv keeps only its input (the block's input, kept anyway) for its backward pass, so it
        # runs outside the recomputed part: recomputation repeats the cheap layers, not the 27-tap conv.
        conv = self.cpe_conv(point.feat, point.neighbours)
        return point.with_feat(maybe_checkpoint(activation_checkpointing, self, self.residuals, point.feat, conv,
                                                patches))

    def residuals(self, x: Tensor, conv: Tensor, patches: PatchIndex) -> Tensor:
        """The three residual branches on (P, C) features, given the xCPE conv's (P, C) output; returns (P, C)."""
        x = x + self.cpe_norm(self.cpe_linear(conv))
        x = x + self.drop_path(self.attn(self.norm1(x), patches))
        return x + self.drop_path(self.mlp(self.norm2(x)))


def _blocks(depth: int, channels: int, heads: int, drop: list[float], cfg: PTv3Config) -> nn.ModuleList:
    return nn.ModuleList(Block(channels, heads, i, cfg.patch_size, cfg.mlp_ratio, cfg.qkv_bias, drop[i])
                         for i in range(depth))


class PTv3(nn.Module):
    """PTv3 encoder-decoder on batches of unit-cube chunks.

    Args:
        config: ``PTv3Config`` or a registered name ("base", "tiny").
        in_channels: C_in, width of the input point features.
        activation_checkpointing: recompute each block in the backward pass when training (less
            memory, same results); the attribute of that name can be changed later.
    """

    def __init__(self, config: PTv3Config | str, in_channels: int, activation_checkpointing: bool = True) -> None:
        super().__init__()
        cfg = ptv3_config(config) if isinstance(config, str) else config
        self.config = cfg
        self.activation_checkpointing = activation_checkpointing
        self.in_channels = in_channels
        enc_c, dec_c = cfg.enc_channels, cfg.dec_channels
        n = len(enc_c)
        self.stem = nn.Sequential(nn.Linear(in_channels, enc_c[0]), nn.BatchNorm1d(enc_c[0]), nn.GELU())
        enc_drop = torch.linspace(0, cfg.drop_path, sum(cfg.enc_depths)).tolist()
        dec_drop = torch.linspace(0, cfg.drop_path, sum(cfg.dec_depths)).tolist()[::-1]
        self.pools = nn.ModuleList(GridPool(enc_c[s - 1], enc_c[s], cfg.pool_reduce) for s in range(1, n))
        self.enc = nn.ModuleList()
        for s in range(n):
            first = sum(cfg.enc_depths[:s])
            self.enc.append(_blocks(cfg.enc_depths[s], enc_c[s], cfg.enc_heads[s], enc_drop[first:], cfg))
        self.unpools = nn.ModuleList()
        self.dec = nn.ModuleList()
        for j in range(n - 1):
            c_in = enc_c[-1] if j == 0 else dec_c[j - 1]
            self.unpools.append(GridUnpool(c_in, enc_c[n - 2 - j], dec_c[j]))
            first = sum(cfg.dec_depths[:j])
            self.dec.append(_blocks(cfg.dec_depths[j], dec_c[j], cfg.dec_heads[j], dec_drop[first:], cfg))

    @property
    def out_channels(self) -> int:
        return self.config.out_channels

    def forward(self, coord: Tensor, feat: Tensor, offset: Tensor) -> Tensor:
        """Per-point features of a batch of chunks.

        Args:
            coord: (P, 3) float coordinates in [0, 1]^3, elements stored one after another.
            feat: (P, C_in) input features.
            offset: (B,) int64 cumulative point counts; element b is rows offset[b-1]:offset[b].
        Returns:
            (P, C_out) features in the input order.
        """
        self._check_inputs(coord, feat, offset)
        cfg = self.config
        counts = torch.diff(offset, prepend=offset.new_zeros(1))
        batch = torch.repeat_interleave(torch.arange(len(offset), device=coord.device), counts)
        orders = shuffle_orders(cfg.orders) if self.training and cfg.shuffle_orders else cfg.orders
        grid, fine = voxelize(coord, cfg.grid_size)
        ckpt = self.activation_checkpointing
        point = make_point(coord, grid, batch, offset, maybe_checkpoint(ckpt, self.stem, self.stem, feat), orders,
                           serial_grid=fine)
        parents: list[tuple[Point, Tensor]] = []
        for s, blocks in enumerate(self.enc):
            if s > 0:
                pooling = grid_pool(point.grid, point.batch, cfg.stride)
                parents.append((point, pooling.cluster))
                point = make_point(
                    segment_reduce(point.coord, pooling.cluster, pooling.num_coarse, "mean"),
                    pooling.grid, pooling.batch,
                    torch.cumsum(torch.bincount(pooling.batch, minlength=len(offset)), 0),
                    maybe_checkpoint(ckpt, self.pools[s - 1], self.pools[s - 1], point.feat, pooling), orders)
            for block in blocks:
                point = block(point, ckpt)
        for unpool, blocks in zip(self.unpools, self.dec):
            parent, cluster = parents.pop()
            point = parent.with_feat(maybe_checkpoint(ckpt, unpool, unpool, point.feat, parent.feat, cluster))
            for block in blocks:
                point = block(point, ckpt)
        return point.feat

    def _check_inputs(self, coord: Tensor, feat: Tensor, offset: Tensor) -> None:
        p = coord.shape[0]
        if coord.ndim != 2 or coord.shape[1] != 3 or not coord.is_floating_point():
            raise ValidationError(f"PTv3: coord must be a (P, 3) float tensor, got {tuple(coord.shape)} {coord.dtype}")
        if feat.shape != (p, self.in_channels):
            raise ValidationError(f"PTv3: feat must have shape ({p}, {self.in_channels}), got {tuple(feat.shape)}")
        if offset.ndim != 1 or offset.dtype != torch.long or len(offset) == 0:
            raise ValidationError(f"PTv3: offset must be a non-empty (B,) int64 tensor, got {tuple(offset.shape)} "
                                  f"{offset.dtype}")
        counts = torch.diff(offset, prepend=offset.new_zeros(1))
        if int(offset[-1]) != p or bool((counts <= 0).any()):
            raise ValidationError(f"PTv3: offset must increase strictly and end at P = {p}, got {offset.tolist()[:8]}")
        if not (torch.isfinite(coord).all() and torch.isfinite(feat).all()):
            raise ValidationError("PTv3: coord and feat must be finite (found NaN or inf)")
