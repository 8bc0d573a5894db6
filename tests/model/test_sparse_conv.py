"""Submanifold sparse conv against dense conv3d on a voxelised grid."""

import torch
import torch.nn.functional as F

from ggpt.model.sparse_conv import SubMConv3d, build_neighbour_map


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
    assert nmap.point_voxel is None and nmap.index.shape == (900, 27)
    got = conv(feat, nmap)
    expected = dense_reference(conv, grid, batch, feat, size)
    assert torch.allclose(got.double(), expected, atol=1e-5)


def test_batch_elements_do_not_see_each_other():
    grid = torch.tensor([[3, 3, 3], [3, 3, 4]])
    nmap = build_neighbour_map(grid, torch.tensor([0, 1]))
    assert torch.equal(nmap.index[:, 13], torch.tensor([0, 1]))
    assert (nmap.index >= 0).sum() == 2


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
