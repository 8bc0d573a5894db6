"""GGPT network: embedding layout, head, the base config, and overfitting one chunk."""

import math

import pytest
import torch

from ggpt.model.ggpt_net import GGPTNet, positional_encoding
from ggpt.model.losses import ggpt_loss
from ggpt.types import ValidationError


def sheet_chunk(n_dense=2400, n_guidance=600):
    """A wavy sheet: dense points with a smooth 3 cm distortion, guidance points exact and linked."""
    uv = torch.rand(n_dense, 2) * 0.8 + 0.1
    gt = torch.cat([uv, 0.5 + 0.1 * torch.sin(5 * uv[:, :1]) * torch.cos(4 * uv[:, 1:])], dim=1)
    distortion = 0.03 * torch.stack([torch.sin(3 * gt[:, 1]), torch.cos(2 * gt[:, 0]),
                                     torch.sin(4 * gt[:, 0] + gt[:, 1])], dim=1)
    linked = torch.randperm(n_dense)[:n_guidance]
    coords = torch.cat([gt + distortion, gt[linked]])
    is_guidance = torch.arange(n_dense + n_guidance) >= n_dense
    link = torch.zeros_like(coords)
    link[linked] = gt[linked]
    has_link = torch.zeros(n_dense + n_guidance, dtype=torch.bool)
    has_link[linked] = True
    return coords, is_guidance, link, has_link, torch.cat([gt, gt[linked]])


def test_positional_encoding_hand_computed():
    pe = positional_encoding(torch.tensor([[0.25, 0.5, 0.0]]), 4)
    assert pe.shape == (1, 24)
    # Layout: sin of (coordinate j, band k) at 4 j + k, then the cosines.
    assert pe[0, 0].item() == pytest.approx(math.sin(math.pi * 0.25))
    assert pe[0, 3].item() == pytest.approx(math.sin(8 * math.pi * 0.25), abs=1e-6)
    assert pe[0, 4 + 1].item() == pytest.approx(math.sin(2 * math.pi * 0.5), abs=1e-6)
    assert pe[0, 12 + 8].item() == pytest.approx(1.0)


def test_embedding_layout_and_zero_padding():
    net = GGPTNet("tiny")
    coords = torch.tensor([[0.1, 0.2, 0.3], [0.4, 0.5, 0.6], [0.7, 0.8, 0.9]])
    is_guidance = torch.tensor([True, False, False])
    link = torch.tensor([[0.0, 0.0, 0.0], [0.45, 0.5, 0.6], [float("nan")] * 3])
    has_link = torch.tensor([False, True, False])
    z = net.embed(coords, is_guidance, link, has_link)
    assert z.shape == (3, 67) == (3, net.config.embed_dim)
    assert torch.allclose(z[:, :24], positional_encoding(coords, 4))
    assert torch.equal(z[0, 24:40], net.type_tokens.weight[1]) and torch.equal(z[1, 24:40], net.type_tokens.weight[0])
    assert torch.allclose(z[1, 40:64], positional_encoding(link[1:2], 4)[0])
    assert torch.allclose(z[1, 64:], torch.tensor([0.05, 0.0, 0.0]))
    assert torch.equal(z[[0, 2], 40:], torch.zeros(2, 27))


def test_untrained_net_returns_its_input_with_confidence_two():
    net = GGPTNet("tiny")
    coords, is_guidance, link, has_link, _ = sheet_chunk(500, 100)
    x_hat, conf = net(coords, is_guidance, link, has_link, torch.tensor([250, 600]))
    assert torch.equal(x_hat, coords) and torch.all(conf == 2.0)


def test_links_must_start_at_dense_points():
    net = GGPTNet("tiny")
    coords, is_guidance, link, has_link, _ = sheet_chunk(200, 50)
    has_link[-1] = True
    with pytest.raises(ValidationError, match="False for guidance"):
        net(coords, is_guidance, link, has_link, torch.tensor([250]))


def test_base_builds_and_runs_forward_on_a_small_chunk():
    net = GGPTNet("base").eval()
    coords, is_guidance, link, has_link, _ = sheet_chunk(1200, 300)
    with torch.no_grad():
        x_hat, conf = net(coords, is_guidance, link, has_link, torch.tensor([1500]))
    assert x_hat.shape == (1500, 3) and conf.shape == (1500,)
    assert sum(p.numel() for p in net.parameters()) == pytest.approx(47.76e6, rel=0.01)


def test_tiny_overfits_one_chunk():
    coords, is_guidance, link, has_link, x_gt = sheet_chunk()
    offsets = torch.tensor([len(coords)])
    dense = ~is_guidance
    net = GGPTNet("tiny", activation_checkpointing=False)  # equal results (tested below), less work on small chunks
    # The confidence c grows as the fit improves and scales the gradients up with it; a short
    # one-cycle schedule ends before that makes Adam overshoot (40 steps: about 20x on several seeds).
    steps = 40
    opt = torch.optim.Adam(net.parameters(), lr=7e-4)
    schedule = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=7e-4, total_steps=steps, pct_start=0.15)

    def dense_error():
        with torch.no_grad():
            x_hat, _ = net(coords, is_guidance, link, has_link, offsets)
        return torch.linalg.vector_norm(x_hat[dense] - x_gt[dense], dim=1).mean().item()

    start = dense_error()
    for _ in range(steps):
        x_hat, conf = net(coords, is_guidance, link, has_link, offsets)
        loss = ggpt_loss(x_hat, conf, x_gt, dense, link, has_link).total
        opt.zero_grad()
        loss.backward()
        opt.step()
        schedule.step()
    assert dense_error() < start / 10


def test_checkpointed_sliced_head_matches_the_plain_forward(monkeypatch):
    """Activation checkpointing and the head run on slices of rows give the plain outputs and gradients."""
    coords, is_guidance, link, has_link, x_gt = sheet_chunk(900, 250)
    offsets = torch.tensor([1150])
    net = GGPTNet("tiny").train()
    torch.nn.init.normal_(net.head[-1].weight, std=0.1)  # the zero-initialised last layer would stop the gradients
    results = []
    for enabled, head_rows in ((True, 256), (False, 1 << 30)):
        monkeypatch.setattr(GGPTNet, "HEAD_ROWS", head_rows)
        net.activation_checkpointing = enabled
        torch.manual_seed(3)
        x_hat, conf = net(coords, is_guidance, link, has_link, offsets)
        ggpt_loss(x_hat, conf, x_gt, ~is_guidance, link, has_link).total.backward()
        results.append((x_hat.detach(), conf.detach(), {n: p.grad.clone() for n, p in net.named_parameters()}))
        net.zero_grad(set_to_none=True)
    (xa, ca, ga), (xb, cb, gb) = results
    assert torch.allclose(xa, xb, atol=1e-6) and torch.allclose(ca, cb, atol=1e-6)
    assert all(torch.allclose(ga[n], gb[n], atol=1e-6) for n in ga)
    assert ga["type_tokens.weight"].abs().sum() > 0 and ga["backbone.stem.0.weight"].abs().sum() > 0


def test_offset_scale_scales_the_offsets_and_old_configs_read_as_one():
    import dataclasses

    from ggpt.model.ggpt_net import GGPTConfig, ggpt_config

    torch.manual_seed(0)
    plain = GGPTNet("tiny")
    torch.nn.init.normal_(plain.head[-1].weight, std=0.1)  # a trained-looking head: nonzero offsets
    scaled = GGPTNet(dataclasses.replace(ggpt_config("tiny"), offset_scale=0.02))
    scaled.load_state_dict(plain.state_dict())
    plain.eval(), scaled.eval()  # no DropPath draws
    coords, is_guidance, link, has_link, _ = sheet_chunk(400, 80)
    offsets = torch.tensor([480])
    with torch.no_grad():
        x1, c1 = plain(coords, is_guidance, link, has_link, offsets)
        x2, c2 = scaled(coords, is_guidance, link, has_link, offsets)
    assert (x1 - coords).abs().max() > 1e-3
    torch.testing.assert_close(x2 - coords, 0.02 * (x1 - coords), rtol=1e-4, atol=1e-7)
    torch.testing.assert_close(c2, c1)  # the confidence is not scaled
    old = ggpt_config("tiny").to_dict()
    old.pop("offset_scale")  # a config written before the field existed
    assert GGPTConfig.from_dict(old).offset_scale == 1.0
