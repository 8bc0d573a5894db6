"""PTv3 backbone: shapes, input-order invariance, configs and parameter count."""

import pytest
import torch

from ggpt.model.ptv3 import PTv3, PTv3Config, make_point, ptv3_config, voxelize
from ggpt.types import ValidationError


def surface_chunks(counts, c_in):
    """Points on a wavy sheet inside the unit cube, one chunk per count."""
    coords = []
    for n in counts:
        uv = torch.rand(n, 2)
        coords.append(torch.cat([uv, 0.5 + 0.2 * torch.sin(6 * uv[:, :1]) * torch.cos(4 * uv[:, 1:])], dim=1))
    coord = torch.cat(coords)
    return coord, torch.randn(len(coord), c_in), torch.tensor(counts).cumsum(0)


def test_output_shape_and_gradients():
    model = PTv3("tiny", in_channels=7)
    coord, feat, offset = surface_chunks([900, 1300], 7)
    out = model(coord, feat, offset)
    assert out.shape == (2200, model.out_channels) == (2200, 48)
    out.square().mean().backward()
    assert all(p.grad is not None for p in model.parameters())


def test_eval_output_does_not_depend_on_point_order():
    model = PTv3("tiny", in_channels=7).eval()
    coord, feat, offset = surface_chunks([1500, 700], 7)
    # Duplicate some points so that voxels are shared and sequences have ties at the grid resolution.
    coord[100:150] = coord[:50] + 1e-4
    perm = torch.cat([torch.randperm(1500), torch.randperm(700) + 1500])
    with torch.no_grad():
        out = model(coord, feat, offset)
        out_perm = model(coord[perm], feat[perm], offset)
    assert torch.allclose(out_perm, out[perm], atol=1e-5)


def test_batch_elements_are_independent_when_large_enough():
    model = PTv3(PTv3Config(enc_depths=(1, 1), enc_channels=(16, 32), enc_heads=(2, 4), dec_depths=(1,),
                            dec_channels=(16,), dec_heads=(2,), patch_size=64), in_channels=4).eval()
    coord, feat, offset = surface_chunks([800, 600], 4)
    with torch.no_grad():
        both = model(coord, feat, offset)
        first = model(coord[:800], feat[:800], offset[:1])
    assert torch.allclose(both[:800], first, atol=1e-5)


def test_training_shuffles_orders_eval_does_not():
    model = PTv3("tiny", in_channels=4)
    coord, feat, offset = surface_chunks([500], 4)
    with torch.no_grad():
        model.train()
        runs = {tuple(model(coord, feat, offset)[0].tolist()) for _ in range(6)}
        model.eval()
        evals = {tuple(model(coord, feat, offset)[0].tolist()) for _ in range(2)}
    assert len(runs) > 1 and len(evals) == 1


def test_voxelize_fine_cells_refine_grid_cells():
    coord = torch.rand(1000, 3)
    coord[0] = 1.0
    grid, fine = voxelize(coord, 384)
    assert grid.max() == 383 and fine.max() < 2 ** 16
    assert torch.equal(grid, (coord * 384).floor().long().clamp(max=383))
    assert torch.equal(fine >> 7, grid)


def test_level_caches_are_shared_between_feature_updates():
    grid = torch.randint(0, 50, (300, 3))
    batch = torch.zeros(300, dtype=torch.long)
    point = make_point(grid.float() / 50, grid, batch, torch.tensor([300]), torch.randn(300, 8), ("z", "hilbert"))
    index = point.patch_index(3, 64)
    assert point.with_feat(torch.zeros(300, 2)).patch_index(1, 64) is index


def test_configs_and_parameter_counts():
    base, tiny = PTv3("base", 67), PTv3("tiny", 67)
    n_base = sum(p.numel() for p in base.parameters())
    n_tiny = sum(p.numel() for p in tiny.parameters())
    assert 47.0e6 < n_base < 48.0e6  # the paper's 53 M includes more than this; see model/README.md
    assert 2e6 < n_tiny < 6e6
    assert ptv3_config("base") == PTv3Config() and ptv3_config("base") is not ptv3_config("base")
    with pytest.raises(KeyError, match="tiny"):
        ptv3_config("huge")
    with pytest.raises(ValueError, match="decoder"):
        PTv3Config(dec_depths=(2, 2))


def test_base_runs_forward_on_a_small_chunk():
    model = PTv3("base", in_channels=5).eval()
    coord, feat, offset = surface_chunks([1500], 5)
    with torch.no_grad():
        out = model(coord, feat, offset)
    assert out.shape == (1500, 96) and torch.isfinite(out).all()


def test_bad_inputs_fail_early():
    model = PTv3("tiny", in_channels=4)
    coord, feat, offset = surface_chunks([100, 100], 4)
    with pytest.raises(ValidationError, match="end at P = 200"):
        model(coord, feat, torch.tensor([100, 150]))
    with pytest.raises(ValidationError, match=r"feat must have shape \(200, 4\)"):
        model(coord, feat[:, :3], offset)
    coord[5, 1] = float("nan")
    with pytest.raises(ValidationError, match="finite"):
        model(coord, feat, offset)


def _train_step(model, coord, feat, offset, g_out, seed=7):
    torch.manual_seed(seed)  # order shuffling and DropPath draw from the global generator
    out = model(coord, feat, offset)
    out.backward(g_out)
    grads = {n: p.grad.clone() for n, p in model.named_parameters()}
    grads["input"] = feat.grad.clone()
    model.zero_grad(set_to_none=True)
    feat.grad = None
    return out.detach(), grads, {n: b.clone() for n, b in model.named_buffers()}


def test_activation_checkpointing_keeps_outputs_gradients_and_running_stats():
    """DropPath on, orders shuffled, BatchNorm in training: recomputation must not change any of it."""
    cfg = PTv3Config(enc_depths=(1, 2), enc_channels=(16, 24), enc_heads=(2, 3), dec_depths=(1,),
                     dec_channels=(16,), dec_heads=(2,), patch_size=32, drop_path=0.5)
    model = PTv3(cfg, in_channels=5).train()
    start = {k: v.clone() for k, v in model.state_dict().items()}
    coord, feat, offset = surface_chunks([400, 300], 5)
    feat.requires_grad_(True)
    g_out = torch.randn(700, 16)
    runs = []
    for enabled in (True, False):
        model.load_state_dict(start)
        model.activation_checkpointing = enabled
        runs.append(_train_step(model, coord, feat, offset, g_out))
    (out_a, grads_a, bufs_a), (out_b, grads_b, bufs_b) = runs
    assert torch.allclose(out_a, out_b, atol=1e-6)
    assert all(torch.allclose(grads_a[n], grads_b[n], atol=1e-6) for n in grads_a)
    assert all(torch.equal(bufs_a[n], bufs_b[n]) for n in bufs_a)
    assert int(bufs_a["stem.1.num_batches_tracked"]) == 1  # updated once, not again by the recomputation
    model.load_state_dict(start)
    other_seed, _, _ = _train_step(model, coord, feat, offset, g_out, seed=8)
    assert not torch.allclose(other_seed, out_a, atol=1e-3)  # the randomness the recomputation had to replay
