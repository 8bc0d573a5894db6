"""Space-filling-curve serialization of voxel grids (PTv3, Wu et al. 2024, sec. 3.1).

A point cloud becomes a sequence by sorting its integer grid coordinates along a
space-filling curve. Four curves are used, as in PTv3: z-order (Morton) and
Hilbert, each also with the x and y axes swapped ("-trans"). A code carries the
batch index in its high bits, so one sort groups the points by batch element and
orders each element along the curve.

Bit layout of a code of depth ``d`` (``d`` bits per axis, ``3 d + batch bits <= 63``)::

    code = batch << 3d | curve(x, y, z)

Morton: bit ``3i + 2`` of the curve index is bit ``i`` of x, ``3i + 1`` of y, ``3i``
of z. Hilbert: the curve of Skilling's transpose algorithm ("Programming the Hilbert
curve", 2004), evaluated as a state machine three levels at a time (4x fewer tensor
ops than the bitwise algorithm); consecutive indices are face-adjacent (6-neighbour)
cells, and the index of a cell's parent (coordinates >> 1) is the cell's index >> 3.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import torch
from torch import Tensor

ORDERS: tuple[str, ...] = ("z", "z-trans", "hilbert", "hilbert-trans")
MAX_DEPTH = 16  # bits per axis; leaves 63 - 48 = 15 bits for the batch index


def _check_grid(grid: Tensor, depth: int) -> None:
    if grid.ndim != 2 or grid.shape[1] != 3:
        raise ValueError(f"serialization: grid must have shape (N, 3), got {tuple(grid.shape)}")
    if grid.dtype != torch.long:
        raise ValueError(f"serialization: grid must be int64, got {grid.dtype}")
    if not 1 <= depth <= MAX_DEPTH:
        raise ValueError(f"serialization: depth must be in [1, {MAX_DEPTH}], got {depth}")
    if grid.numel() and (grid.min() < 0 or grid.max() >= (1 << depth)):
        raise ValueError(f"serialization: grid coordinates must lie in [0, 2^{depth}), "
                         f"got [{int(grid.min())}, {int(grid.max())}]")


def _spread_bits(v: Tensor) -> Tensor:
    """Insert two zero bits above each of the low 21 bits of ``v``: bit i moves to bit 3i."""
    v = v & 0x1FFFFF
    v = (v | (v << 32)) & 0x1F00000000FFFF
    v = (v | (v << 16)) & 0x1F0000FF0000FF
    v = (v | (v << 8)) & 0x100F00F00F00F00F
    v = (v | (v << 4)) & 0x10C30C30C30C30C3
    v = (v | (v << 2)) & 0x1249249249249249
    return v


def morton_encode(grid: Tensor, depth: int = MAX_DEPTH) -> Tensor:
    """Z-order (Morton) index of integer cells.

    Args:
        grid: (N, 3) int64 cell coordinates in [0, 2^depth).
        depth: bits per axis.
    Returns:
        (N,) int64 indices in [0, 2^(3 depth)).
    """
    _check_grid(grid, depth)
    return (_spread_bits(grid[:, 0]) << 2) | (_spread_bits(grid[:, 1]) << 1) | _spread_bits(grid[:, 2])


def _skilling(grid: Tensor, depth: int) -> Tensor:
    """Hilbert index by Skilling's transpose algorithm; (N, 3) int64 -> (N,) int64."""
    x = [grid[:, i].clone() for i in range(3)]
    q = 1 << (depth - 1)
    while q > 1:  # undo excess work: invert or exchange low bits, top bit first
        low = q - 1
        for i in range(3):
            bit = (x[i] & q) != 0
            t = torch.where(bit, low, (x[0] ^ x[i]) & low)
            x[0] = x[0] ^ t
            x[i] = torch.where(bit, x[i], x[i] ^ t)
        q >>= 1
    x[1] = x[1] ^ x[0]  # Gray encode
    x[2] = x[2] ^ x[1]
    t = torch.zeros_like(x[2])
    q = 1 << (depth - 1)
    while q > 1:
        t = torch.where((x[2] & q) != 0, t ^ (q - 1), t)
        q >>= 1
    x = [xi ^ t for xi in x]
    # The transposed index: bit j of x[0], x[1], x[2] give bits 3j + 2, 3j + 1, 3j.
    return (_spread_bits(x[0]) << 2) | (_spread_bits(x[1]) << 1) | _spread_bits(x[2])


@functools.lru_cache(maxsize=None)
def _hilbert_tables() -> dict[int, tuple[Tensor, Tensor]]:
    """State machine of Skilling's curve: per levels-at-once n, (digit, next state) tables of S * 8^n.

    A state is the octant -> digit permutation of a sub-cube; every state is the top-level
    permutation composed with a cube symmetry g, and the child state of octant o is the
    top-level child pattern of g(o), composed with g. Built by breadth-first search from the
    depth-2 Skilling codes of the 4^3 cells.
    """
    r = torch.arange(4)
    cells = torch.cartesian_prod(r, r, r)
    code = _skilling(cells, 2)
    top = ((cells >> 1) * torch.tensor([4, 2, 1])).sum(1)
    child = ((cells & 1) * torch.tensor([4, 2, 1])).sum(1)
    base = [0] * 8
    pattern = [[0] * 8 for _ in range(8)]
    for o, c, k in zip(top.tolist(), child.tolist(), code.tolist()):
        base[o] = k >> 3
        pattern[o][c] = k & 7
    base_inv = [base.index(d) for d in range(8)]
    states, digit, nxt = [tuple(base)], [], []
    i = 0
    while i < len(states):
        perm = states[i]
        g = [base_inv[perm[c]] for c in range(8)]
        row_next = []
        for o in range(8):
            child_perm = tuple(pattern[g[o]][g[c]] for c in range(8))
            if child_perm not in states:
                states.append(child_perm)
            row_next.append(states.index(child_perm))
        digit.append(list(perm))
        nxt.append(row_next)
        i += 1
    d1, n1 = torch.tensor(digit).flatten(), torch.tensor(nxt).flatten()
    tables = {1: (d1, n1)}
    # Three levels at once: compose the one-level tables over all 512 octant triples.
    state = torch.arange(len(states)).repeat_interleave(512)
    triple = torch.arange(512).repeat(len(states))
    d3 = torch.zeros_like(state)
    for shift in (6, 3, 0):
        idx = state * 8 + ((triple >> shift) & 7)
        d3 = (d3 << 3) | d1[idx]
        state = n1[idx]
    tables[3] = (d3, state)
    return tables


def hilbert_encode(grid: Tensor, depth: int = MAX_DEPTH) -> Tensor:
    """Hilbert index of integer cells (Skilling's curve, read three levels at a time from tables).

    Args:
        grid: (N, 3) int64 cell coordinates in [0, 2^depth).
        depth: bits per axis.
    Returns:
        (N,) int64 indices in [0, 2^(3 depth)).
    """
    morton = morton_encode(grid, depth)
    tables = {n: (d.to(grid.device), s.to(grid.device)) for n, (d, s) in _hilbert_tables().items()}
    state = torch.zeros_like(morton)
    code = torch.zeros_like(morton)
    level = depth
    while level > 0:
        n = 3 if level >= 3 else 1
        level -= n
        digit, nxt = tables[n]
        idx = (state << (3 * n)) | ((morton >> (3 * level)) & ((1 << (3 * n)) - 1))
        code = (code << (3 * n)) | digit[idx]
        state = nxt[idx]
    return code


def encode(grid: Tensor, batch: Tensor, order: str, depth: int = MAX_DEPTH) -> Tensor:
    """Serialization code of one order, with the batch index in the high bits.

    Args:
        grid: (N, 3) int64 cell coordinates in [0, 2^depth).
        batch: (N,) int64 batch index of each cell.
        order: one of ``ORDERS``; "-trans" swaps the x and y axes first.
        depth: bits per axis.
    Returns:
        (N,) int64 codes ``batch << 3 depth | curve index``.
    """
    if order not in ORDERS:
        raise ValueError(f"serialization: unknown order {order!r}, expected one of {ORDERS}")
    if batch.shape != grid.shape[:1]:
        raise ValueError(f"serialization: batch must have shape ({grid.shape[0]},), got {tuple(batch.shape)}")
    if batch.numel() and int(batch.max()) >= (1 << (63 - 3 * depth)):
        raise ValueError(f"serialization: batch index {int(batch.max())} does not fit in "
                         f"{63 - 3 * depth} bits at depth {depth}")
    if order.endswith("-trans"):
        grid = grid[:, [1, 0, 2]]
    curve = morton_encode(grid, depth) if order.startswith("z") else hilbert_encode(grid, depth)
    return (batch.long() << (3 * depth)) | curve


@dataclass
class Serialization:
    """Codes and sort permutations of one point set under several orders.

    Attributes:
        orders: the S order names, in the sequence blocks use them.
        code: (S, N) int64 codes.
        order: (S, N) int64; ``order[s]`` sorts the points by ``code[s]``.
        inverse: (S, N) int64; ``inverse[s][order[s]] == arange(N)``.
    """

    orders: tuple[str, ...]
    code: Tensor
    order: Tensor
    inverse: Tensor


def serialize(grid: Tensor, batch: Tensor, orders: tuple[str, ...] = ORDERS,
              depth: int = MAX_DEPTH) -> Serialization:
    """Codes and sort permutations of a point set under each of ``orders``.

    Args:
        grid: (N, 3) int64 cell coordinates in [0, 2^depth).
        batch: (N,) int64 batch index.
        orders: order names (see ``ORDERS``).
        depth: bits per axis.
    Returns:
        ``Serialization`` with (S, N) tensors, S = len(orders).
    """
    code = torch.stack([encode(grid, batch, o, depth) for o in orders])
    order = torch.argsort(code, dim=1)
    inverse = torch.empty_like(order)
    inverse.scatter_(1, order, torch.arange(grid.shape[0], device=grid.device).expand_as(order))
    return Serialization(tuple(orders), code, order, inverse)


def shuffle_orders(orders: tuple[str, ...] = ORDERS, generator: torch.Generator | None = None) -> tuple[str, ...]:
    """A random permutation of ``orders`` (PTv3's order shuffling; use in training only).

    Args:
        orders: order names.
        generator: optional torch random generator.
    Returns:
        The same names in a random sequence.
    """
    perm = torch.randperm(len(orders), generator=generator).tolist()
    return tuple(orders[i] for i in perm)
