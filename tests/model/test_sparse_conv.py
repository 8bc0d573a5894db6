"""Submanifold sparse conv against dense conv3d, a per-voxel loop and the autograd implementation it replaced."""

import pytest
import torch
import torch.nn.functional as F

from ggpt.model import sparse_conv
from ggpt.model.sparse_conv import SubMConv3d, build_neighbour_map, submanifold_conv3d


def dense_reference(conv: SubMConv3d, grid, batch, feat, size):
    """Scatter into a dense (B, C, S, S, S) volume, conv3d with padding 1, read occupied voxels."""
    n_batch = int(batch.max()) + 1
    volume = torch.zeros(n_batch, feat.shape[1], size, size, size, dtype=torch.float64)
    volume[batch, :, grid[:, 0], grid[:, 1], grid[:, 2]] = feat.double()
    weight = conv.weight.detach().double().permute(2, 1, 0).reshape(-1, feat.shape[1], 3, 3, 3)
    out = F.conv3d(volume, weight, conv.bias.detach().double(), padding=1)
    return out[batch, :, grid[:, 0], grid[:, 1], grid[:, 2]]


def unique_voxels(n, size, n_batch):
    cells = torch.randperm(n_batch * size ** 3)[:n]
    batch, rest = cells // size ** 3, cells % size ** 3
    grid = torch.stack([rest // size ** 2, rest // size % size, rest % size], dim=1)
    return grid, batch


def test_matches_dense_conv3d_on_occupied_voxels():
    size, c_in, c_out = 12, 5, 7
    grid, batch = unique_voxels(900, size, n_batch=2)
    feat = torch.randn(900, c_in)
    conv = SubMConv3d(c_in, c_out)
    nmap = build_neighbour_map(grid, batch)
    assert nmap.point_voxel is None and nmap.num_rows == 900
    got = conv(feat, nmap)
    expected = dense_reference(conv, grid, batch, feat, size)
    assert torch.allclose(got.double(), expected, atol=1e-5)


def test_batch_elements_do_not_see_each_other():
    grid = torch.tensor([[3, 3, 3], [3, 3, 4]])
    nmap = build_neighbour_map(grid, torch.tensor([0, 1]))
    assert nmap.num_rows == 2 and nmap.out_rows.numel() == 0 and nmap.in_rows.numel() == 0


def test_shared_voxels_use_the_voxel_mean():
    size, c = 8, 4
    grid, batch = unique_voxels(150, size, n_batch=1)
    dup = torch.randint(0, 150, (100,))
    all_grid, all_batch = torch.cat([grid, grid[dup]]), torch.cat([batch, batch[dup]])
    feat = torch.randn(250, c)
    conv = SubMConv3d(c, c)
    nmap = build_neighbour_map(all_grid, all_batch)
    assert nmap.point_voxel is not None and nmap.num_rows == 150
    got = conv(feat, nmap)
    mean = torch.zeros(150, c).index_add_(0, torch.cat([torch.arange(150), dup]), feat)
    mean /= torch.bincount(torch.cat([torch.arange(150), dup]), minlength=150)[:, None]
    expected = dense_reference(conv, grid, batch, mean, size)
    assert torch.allclose(got.double(), expected[torch.cat([torch.arange(150), dup])], atol=1e-5)


def test_gradients_flow_to_weights_and_features():
    grid, batch = unique_voxels(200, 6, n_batch=1)
    feat = torch.randn(200, 3, requires_grad=True)
    conv = SubMConv3d(3, 2)
    conv(feat, build_neighbour_map(grid, batch)).square().sum().backward()
    assert feat.grad.abs().sum() > 0 and conv.weight.grad[0].abs().sum() > 0


def loop_reference(feat, grid, batch, weight, bias):
    """Per voxel, per offset: look the neighbour up in a dict and add its row times that offset's weight."""
    where = {(int(b), *map(int, g)): i for i, (g, b) in enumerate(zip(grid, batch))}
    out = torch.zeros(len(grid), weight.shape[2], dtype=feat.dtype) + bias
    for i, (g, b) in enumerate(zip(grid.tolist(), batch.tolist())):
        for k in range(27):
            d = (k // 9 - 1, k // 3 % 3 - 1, k % 3 - 1)
            j = where.get((b, g[0] + d[0], g[1] + d[1], g[2] + d[2]))
            if j is not None:
                out[i] += feat[j] @ weight[k]
    return out


def autograd_conv(feat, nmap, weight, bias):
    """The implementation before the hand-written backward: gather all pairs, slice per offset, let autograd derive."""
    per_offset = weight.unbind(0)
    centre = torch.addmm(bias, feat, per_offset[13])
    gathered = feat[nmap.in_rows]
    parts = [gathered[lo:hi] @ per_offset[k]
             for k, (lo, hi) in enumerate(zip(nmap.splits[:-1], nmap.splits[1:])) if hi > lo]
    return centre.index_add(0, nmap.out_rows, torch.cat(parts)) if parts else centre


def dense_cloud(n, size, n_batch, seed):
    g = torch.Generator().manual_seed(seed)
    cells = torch.randperm(n_batch * size ** 3, generator=g)[:n]
    batch, rest = cells // size ** 3, cells % size ** 3
    return torch.stack([rest // size ** 2, rest // size % size, rest % size], dim=1), batch


@pytest.mark.parametrize("budget", [None, 7])
def test_forward_and_gradients_match_a_per_voxel_loop(monkeypatch, budget):
    """Dense occupancy (about 40 %, most offsets used); a budget of 7 pairs splits the pairs into many runs."""
    grid, batch = dense_cloud(160, 6, 2, seed=3)
    nmap = build_neighbour_map(grid, batch)
    if budget is not None:
        pack = sparse_conv._runs
        monkeypatch.setattr(sparse_conv, "_runs", lambda splits, _: pack(splits, budget))
        assert len(pack(nmap.splits, budget)) > 20
    feat = torch.randn(160, 4, dtype=torch.float64, requires_grad=True)
    weight = torch.randn(27, 4, 3, dtype=torch.float64, requires_grad=True)
    bias = torch.randn(3, dtype=torch.float64, requires_grad=True)
    g_out = torch.randn(160, 3, dtype=torch.float64)
    got = submanifold_conv3d(feat, nmap, weight, bias)
    got.backward(g_out)
    grads = [t.grad.clone() for t in (feat, weight, bias)]
    for t in (feat, weight, bias):
        t.grad = None
    expected = loop_reference(feat, grid, batch, weight, bias)
    expected.backward(g_out)
    assert torch.allclose(got, expected, atol=1e-12)
    for a, t in zip(grads, (feat, weight, bias)):
        assert torch.allclose(a, t.grad, atol=1e-12)


def test_runs_pack_whole_offset_groups_within_the_budget():
    splits = [0, 3, 3, 10, 11, 30] + [30] * 23
    runs = sparse_conv._runs(splits, 8)
    assert [(lo, hi) for lo, hi, _ in runs] == [(0, 3), (3, 11), (11, 30)]
    assert [[k for k, _, _ in groups] for _, _, groups in runs] == [[0], [2, 3], [4]]


def test_matches_the_autograd_implementation_it_replaced():
    grid, batch = unique_voxels(700, 10, n_batch=2)
    nmap = build_neighbour_map(grid, batch)
    feat = torch.randn(700, 6, requires_grad=True)
    conv = SubMConv3d(6, 5)
    g_out = torch.randn(700, 5)
    conv(feat, nmap).backward(g_out)
    grads = [feat.grad.clone(), conv.weight.grad.clone(), conv.bias.grad.clone()]
    feat.grad = None
    conv.zero_grad()
    autograd_conv(feat, nmap, conv.weight, conv.bias).backward(g_out)
    for a, b in zip(grads, [feat.grad, conv.weight.grad, conv.bias.grad]):
        assert torch.allclose(a, b, atol=2e-6)


def test_gradcheck_with_shared_voxels():
    grid, batch = dense_cloud(40, 4, 1, seed=5)
    dup = torch.randint(0, 40, (25,))
    nmap = build_neighbour_map(torch.cat([grid, grid[dup]]), torch.cat([batch, batch[dup]]))
    assert nmap.point_voxel is not None
    feat = torch.randn(65, 3, dtype=torch.float64, requires_grad=True)
    weight = torch.randn(27, 3, 2, dtype=torch.float64, requires_grad=True)
    bias = torch.randn(2, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda f, w, b: submanifold_conv3d(f, nmap, w, b), (feat, weight, bias))


def test_under_bf16_autocast_it_multiplies_in_bf16_and_trains_the_float32_weight():
    """Autocast does not reach inside the hand-written backward: the conv casts to autocast's dtype itself."""
    size, c = 10, 16
    grid, batch = unique_voxels(600, size, n_batch=1)
    feat = torch.randn(600, c)
    conv = SubMConv3d(c, c)
    nmap = build_neighbour_map(grid, batch)
    want = dense_reference(conv, grid, batch, feat, size)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        got = conv(feat, nmap)
    assert got.dtype == torch.bfloat16
    err = (got.double() - want).abs().max() / want.abs().max()
    assert 1e-5 < err < 2e-2  # bf16 rounding: neither float32 exact nor wrong
    got.float().square().sum().backward()
    assert conv.weight.grad.dtype == torch.float32 and conv.weight.grad.abs().sum() > 0
