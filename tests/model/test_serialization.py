"""Serialization codes against plain bit-by-bit references and locality properties."""

import pytest
import torch

from ggpt.model.serialization import (ORDERS, encode, hilbert_encode, morton_encode, serialize,
                                      shuffle_orders)


def morton_reference(x: int, y: int, z: int, depth: int) -> int:
    """Interleave bits one at a time: x is the most significant bit of each triplet."""
    code = 0
    for i in range(depth):
        code |= ((x >> i) & 1) << (3 * i + 2)
        code |= ((y >> i) & 1) << (3 * i + 1)
        code |= ((z >> i) & 1) << (3 * i)
    return code


def hilbert_reference(x: int, y: int, z: int, depth: int) -> int:
    """Skilling's AxesToTranspose on Python ints, then read the transposed index bit by bit."""
    axes = [x, y, z]
    m = 1 << (depth - 1)
    q = m
    while q > 1:
        p = q - 1
        for i in range(3):
            if axes[i] & q:
                axes[0] ^= p
            else:
                t = (axes[0] ^ axes[i]) & p
                axes[0] ^= t
                axes[i] ^= t
        q >>= 1
    for i in range(1, 3):
        axes[i] ^= axes[i - 1]
    t = 0
    q = m
    while q > 1:
        if axes[2] & q:
            t ^= q - 1
        q >>= 1
    axes = [a ^ t for a in axes]
    code = 0
    for bit in range(depth - 1, -1, -1):
        for i in range(3):
            code = (code << 1) | ((axes[i] >> bit) & 1)
    return code


def all_cells(depth: int) -> torch.Tensor:
    r = torch.arange(1 << depth)
    return torch.cartesian_prod(r, r, r)


@pytest.mark.parametrize("depth", [1, 5, 16])
def test_morton_matches_bitwise_reference(depth):
    grid = torch.randint(0, 1 << depth, (300, 3))
    codes = morton_encode(grid, depth)
    expected = [morton_reference(*map(int, g), depth) for g in grid]
    assert codes.tolist() == expected


@pytest.mark.parametrize("depth", [1, 4, 16])
def test_hilbert_matches_scalar_reference(depth):
    grid = torch.randint(0, 1 << depth, (300, 3))
    codes = hilbert_encode(grid, depth)
    expected = [hilbert_reference(*map(int, g), depth) for g in grid]
    assert codes.tolist() == expected


@pytest.mark.parametrize("encoder", [morton_encode, hilbert_encode])
def test_codes_are_a_bijection_of_the_cube(encoder):
    depth = 3
    codes = encoder(all_cells(depth), depth)
    assert torch.equal(torch.sort(codes).values, torch.arange(1 << (3 * depth)))


def test_hilbert_consecutive_cells_are_six_neighbours():
    depth = 4
    grid = all_cells(depth)
    walk = grid[torch.argsort(hilbert_encode(grid, depth))]
    steps = (walk[1:] - walk[:-1]).abs().sum(dim=1)
    assert torch.all(steps == 1)


def test_morton_aligned_runs_of_eight_form_a_2x2x2_block():
    depth = 4
    grid = all_cells(depth)
    walk = grid[torch.argsort(morton_encode(grid, depth))].view(-1, 8, 3)
    parents = walk // 2
    assert torch.all(parents == parents[:, :1])
    assert torch.all(walk.amax(1) - walk.amin(1) == 1)


@pytest.mark.parametrize("encoder", [morton_encode, hilbert_encode])
def test_parent_code_is_child_code_shifted(encoder):
    depth = 6
    grid = torch.randint(0, 1 << depth, (500, 3))
    assert torch.equal(encoder(grid // 2, depth - 1), encoder(grid, depth) >> 3)


def test_trans_orders_swap_x_and_y():
    grid = torch.randint(0, 1 << 10, (200, 3))
    batch = torch.zeros(200, dtype=torch.long)
    swapped = grid[:, [1, 0, 2]]
    assert torch.equal(encode(grid, batch, "z-trans"), encode(swapped, batch, "z"))
    assert torch.equal(encode(grid, batch, "hilbert-trans"), encode(swapped, batch, "hilbert"))
    assert not torch.equal(encode(grid, batch, "z-trans"), encode(grid, batch, "z"))


def test_batch_index_sits_in_the_high_bits_and_groups_the_sort():
    depth = 16
    grid = torch.randint(0, 1 << depth, (400, 3))
    batch = torch.randint(0, 5, (400,))
    for order in ORDERS:
        code = encode(grid, batch, order, depth)
        assert torch.equal(code >> (3 * depth), batch)
        sorted_batch = batch[torch.argsort(code)]
        assert torch.all(sorted_batch[1:] >= sorted_batch[:-1])


def test_serialize_order_and_inverse_are_consistent():
    grid = torch.randint(0, 384, (1000, 3))
    batch = torch.randint(0, 3, (1000,))
    s = serialize(grid, batch)
    assert s.code.shape == s.order.shape == s.inverse.shape == (4, 1000)
    for i in range(4):
        assert torch.all(s.code[i][s.order[i]][1:] >= s.code[i][s.order[i]][:-1])
        assert torch.equal(s.order[i][s.inverse[i]], torch.arange(1000))


def test_shuffle_orders_is_a_permutation_that_varies():
    seen = {shuffle_orders() for _ in range(50)}
    assert all(sorted(o) == sorted(ORDERS) for o in seen)
    assert len(seen) > 1


def test_out_of_range_coordinates_are_rejected():
    with pytest.raises(ValueError, match=r"\[0, 2\^4\)"):
        morton_encode(torch.tensor([[0, 16, 0]]), depth=4)
    with pytest.raises(ValueError, match="batch index"):
        encode(torch.zeros(1, 3, dtype=torch.long), torch.tensor([1 << 15]), "z", depth=16)
