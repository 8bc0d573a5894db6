"""Grid pooling and unpooling against per-cell loops."""

import pytest
import torch

from ggpt.model.pooling import GridPool, GridUnpool, grid_pool, segment_reduce


def random_level(n=500, size=20, n_batch=3):
    grid = torch.randint(0, size, (n, 3))
    batch = torch.sort(torch.randint(0, n_batch, (n,))).values
    return grid, batch


def test_cells_are_unique_sorted_and_contain_their_points():
    grid, batch = random_level()
    p = grid_pool(grid, batch, stride=2)
    assert torch.equal(p.grid[p.cluster], grid // 2)
    assert torch.equal(p.batch[p.cluster], batch)
    keys = [(int(b), *map(int, g)) for b, g in zip(p.batch, p.grid)]
    assert keys == sorted(set(keys))
    assert p.num_coarse == len({(int(b), *map(int, g // 2)) for b, g in zip(batch, grid)})


@pytest.mark.parametrize("reduce", ["max", "mean"])
def test_segment_reduce_matches_loop(reduce):
    grid, batch = random_level()
    p = grid_pool(grid, batch)
    values = torch.randn(500, 6)
    got = segment_reduce(values, p.cluster, p.num_coarse, reduce)
    for m in range(p.num_coarse):
        rows = values[p.cluster == m]
        expected = rows.max(0).values if reduce == "max" else rows.mean(0)
        assert torch.allclose(got[m], expected, atol=1e-6)


def test_pool_then_unpool_restores_count_and_order():
    grid, batch = random_level()
    p = grid_pool(grid, batch)
    feat = torch.randn(500, 8)
    pool, unpool = GridPool(8, 16).eval(), GridUnpool(16, 8, 4).eval()
    coarse = pool(feat, p)
    assert coarse.shape == (p.num_coarse, 16)
    fine = unpool(coarse, feat, p.cluster)
    assert fine.shape == (500, 4)
    # Row i belongs to fine point i: its skip term comes from feat[i], its coarse term from its cell.
    expected = unpool.proj(coarse)[p.cluster] + unpool.proj_skip(feat)
    assert torch.allclose(fine, expected)
    perm = torch.randperm(500)
    assert torch.allclose(unpool(coarse, feat[perm], p.cluster[perm]), fine[perm], atol=1e-6)
    # Pooling is blind to the order of the fine points.
    p_perm = grid_pool(grid[perm], batch[perm])
    assert torch.equal(p_perm.grid, p.grid)
    assert torch.allclose(pool(feat[perm], p_perm), coarse, atol=1e-6)
