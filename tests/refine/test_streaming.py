"""The bounded-memory paths of the refiners against the hold-everything code they replaced."""

import gc
import weakref

import pytest
import torch

from ggpt.geometry.align import apply_sim3
from ggpt.refine import ggpt_refiner
from ggpt.refine.align import _fit_sample, align_prior_to_sfm, robust_umeyama, sample_linked, transform_maps
from ggpt.refine.baseline import BaselineConfig, refine_baseline
from ggpt.refine.ggpt_refiner import GGPTRefineConfig, iter_batches, network_pixels, refine_ggpt, run_batch
from ggpt.refine.patches import PatchConfig, inference_chunks, iter_inference_chunks, scene_std
from ggpt.refine.upsample import joint_bilateral_upsample
from ggpt.types import SfMResult


def _sparse_sfm(gt, sfm, keep: float = 0.5, seed: int = 0) -> SfMResult:
    """The exact SfM of the toy scene with only a random share of the pixels linked."""
    g = torch.Generator().manual_seed(seed)
    mask = torch.rand(sfm.guidance_mask.shape, generator=g) < keep
    return SfMResult(sfm.cameras, sfm.points, sfm.colors, sfm.obs_point, sfm.obs_view, sfm.obs_pixel,
                     torch.where(mask[..., None], sfm.guidance, 0.0), mask)


def _wavy_net(coords, is_guidance, link, has_link, offsets):
    """A deterministic stand-in network whose output depends on every input."""
    x = coords + 0.02 * torch.sin(30 * coords) + 0.1 * torch.where(has_link[:, None], link - coords, 0.0)
    return x, 1.0 + coords[:, 0].abs() + is_guidance.float()


def test_sample_linked_is_robust_umeyamas_own_draw(toy):
    gt, prior, sfm = toy
    sfm = _sparse_sfm(gt, sfm)
    mask = sfm.guidance_mask
    num = int(mask.sum())
    assert num > 300
    src, dst = sample_linked(prior.points, sfm.guidance, mask, max_points=300)
    idx = _fit_sample(num, 300)
    assert torch.equal(src, prior.points[mask][idx]) and torch.equal(dst, sfm.guidance[mask][idx])
    full = robust_umeyama(prior.points[mask], sfm.guidance[mask], max_points=300)
    sub = robust_umeyama(src, dst, max_points=300)
    assert torch.equal(full.R, sub.R) and torch.equal(full.t, sub.t) and full.scale == sub.scale
    src, dst = sample_linked(prior.points, sfm.guidance, mask, max_points=num)  # no draw: every linked pixel
    assert torch.equal(src, prior.points[mask]) and torch.equal(dst, sfm.guidance[mask])


def test_transform_maps_is_apply_sim3(toy):
    _, prior, sfm = toy
    sim = align_prior_to_sfm(prior.points, sfm)
    assert torch.equal(transform_maps(sim, prior.points), apply_sim3(sim, prior.points))


def test_scene_std_in_blocks_is_the_plain_formula():
    pts = torch.randn(1001, 3) * torch.tensor([1.0, 3.0, 0.2]) + torch.tensor([5.0, -2.0, 40.0])
    p = pts.double()
    plain = float((p - p.mean(0)).pow(2).sum(-1).mean().sqrt())
    assert scene_std(pts) == plain
    assert scene_std(pts, block=7) == pytest.approx(plain, rel=1e-12)


def test_baseline_global_alignment_is_the_masked_copy_fit(toy):
    gt, prior, sfm = toy
    sfm = _sparse_sfm(gt, sfm)
    cfg = BaselineConfig(per_view=False, field=False)
    sigma = cfg.sigma_frac * 3.0 * scene_std(sfm.points)
    mask = sfm.guidance_mask
    sim = robust_umeyama(prior.points[mask], sfm.guidance[mask], cfg.trim_iters, cfg.trim_mad, sigma)
    assert torch.equal(refine_baseline(prior, sfm, cfg).points, apply_sim3(sim, prior.points))


def test_chunks_made_lazily_are_the_chunks_of_the_list():
    g = torch.Generator().manual_seed(3)
    dense, guide = torch.rand(4000, 3, generator=g), torch.rand(900, 3, generator=g)
    cfg = PatchConfig(min_guidance=20)
    chunks, covered = inference_chunks(dense, guide, cfg, torch.Generator().manual_seed(1))
    lazy_covered = torch.zeros(900, dtype=torch.bool)
    lazy = list(iter_inference_chunks(dense, guide, cfg, torch.Generator().manual_seed(1), lazy_covered))
    assert len(chunks) > 5 and len(lazy) == len(chunks)
    assert all(torch.equal(a.dense_idx, b.dense_idx) and torch.equal(a.guide_idx, b.guide_idx)
               for a, b in zip(chunks, lazy))
    assert torch.equal(covered, lazy_covered) and covered.all()
    budget = 2 * max(c.num_points for c in chunks)
    batches = list(iter_batches(iter(lazy), budget, 3))
    assert [c for b in batches for c in b] == lazy and len(batches) > 2
    assert all(len(b) <= 3 and (len(b) == 1 or sum(c.num_points for c in b) <= budget) for b in batches)


def _refine_ggpt_holding_everything(prior, sfm, net, config):
    """The old ``refine_ggpt``: every chunk and prediction held, then averaged at once (slow twin)."""
    n, h, w, _ = prior.points.shape
    aligned = apply_sim3(align_prior_to_sfm(prior.points, sfm), prior.points)
    proc = network_pixels(n, h, w, config.dense_stride).reshape(-1)
    idx = proc.nonzero()[:, 0]
    dense = aligned.reshape(-1, 3)[idx]
    links, has_link = sfm.guidance.reshape(-1, 3)[idx], sfm.guidance_mask.reshape(-1)[idx]
    gen = torch.Generator().manual_seed(config.seed)
    guide = sfm.points
    if config.max_guidance is not None and guide.shape[0] > config.max_guidance:
        guide = guide[torch.randperm(guide.shape[0], generator=gen)[:config.max_guidance]]
    chunks, _ = inference_chunks(dense, guide, config.patches, gen)
    preds, confs, groups = [], [], []
    for ch in chunks:  # the old greedy grouping of the whole list
        if groups and (sum(c.num_points for c in groups[-1]) + ch.num_points > config.max_batch_points
                       or len(groups[-1]) >= config.max_batch_chunks):
            groups.append([ch])
        elif groups:
            groups[-1].append(ch)
        else:
            groups = [[ch]]
    for group in groups:
        p, c = run_batch(net, group, dense, links, has_link, guide, config)
        preds += p
        confs += c
    total = torch.zeros(dense.shape[0], 3, dtype=torch.float64)
    csum = torch.zeros(dense.shape[0], dtype=torch.float64)
    count = torch.zeros(dense.shape[0], dtype=torch.long)
    for ch, p, c in zip(chunks, preds, confs):
        total.index_add_(0, ch.dense_idx, p.double())
        csum.index_add_(0, ch.dense_idx, c.double())
        count.index_add_(0, ch.dense_idx, torch.ones_like(ch.dense_idx))
    den = count.clamp_min(1).double()
    mean, conf = (total / den[:, None]).float(), (csum / den).float()
    reached = count > 0
    out, out_conf = aligned.reshape(-1, 3).clone(), torch.zeros(n * h * w)
    out[idx[reached]] = mean[reached]
    out_conf[idx[reached]] = conf[reached]
    out, out_conf = out.reshape(n, h, w, 3), out_conf.reshape(n, h, w)
    s = config.dense_stride
    if s > 1:  # the old off-grid fill, on copies
        sigma = config.upsample_sigma_frac * 3.0 * scene_std(sfm.points)
        proc = proc.reshape(n, h, w)
        out, out_conf = out.clone(), out_conf.clone()
        for i in range(n):
            grid_pts = aligned[i, ::s, ::s]
            hit = (out_conf[i, ::s, ::s] > 0).float()[..., None]
            vals = torch.cat([(out[i, ::s, ::s] - grid_pts) * hit, hit, out_conf[i, ::s, ::s, None] * hit], dim=-1)
            up = joint_bilateral_upsample(vals, grid_pts, aligned[i], s, sigma)
            share = up[..., 3]
            fill = ~proc[i] & (share > 0.5)
            safe = share.clamp_min(1e-6)
            out[i][fill] = aligned[i][fill] + (up[..., :3] / safe[..., None])[fill]
            out_conf[i][fill] = (up[..., 4] / safe)[fill]
    return out, out_conf, len(chunks)


@pytest.mark.parametrize("max_guidance", [None, 800])
def test_streamed_ggpt_is_the_hold_everything_path(toy, monkeypatch, max_guidance):
    _, prior, sfm = toy
    cfg = GGPTRefineConfig(patches=PatchConfig(min_guidance=50, half_width_frac=0.1), max_batch_points=1500,
                           max_batch_chunks=3, max_guidance=max_guidance)
    monkeypatch.setattr(ggpt_refiner, "MERGE_BLOCK", 500)  # several merge blocks on a 2304-pixel scene
    before = prior.points.clone()
    pts, conf, num_chunks = _refine_ggpt_holding_everything(prior, sfm, _wavy_net, cfg)
    rec = refine_ggpt(prior, sfm, _wavy_net, cfg)
    assert num_chunks > 6 and (conf > 0).float().mean() > 0.4  # most pixels reached by some chunk
    assert torch.equal(rec.points, pts) and torch.equal(rec.conf, conf)
    assert torch.equal(prior.points, before)  # the output is written into the aligned copy, not the prior


@pytest.mark.parametrize("stride", [2, 3])
def test_streamed_ggpt_with_a_dense_stride_is_the_old_path(toy, stride):
    """Off the grid the output is filled in place of the old copies; every pixel must agree."""
    _, prior, sfm = toy
    cfg = GGPTRefineConfig(patches=PatchConfig(min_guidance=30, half_width_frac=0.15), max_batch_points=800,
                           dense_stride=stride)
    pts, conf, _ = _refine_ggpt_holding_everything(prior, sfm, _wavy_net, cfg)
    rec = refine_ggpt(prior, sfm, _wavy_net, cfg)
    grid = network_pixels(*prior.points.shape[:3], stride)
    filled = ~grid & (conf > 0)
    assert filled.float().mean() > 0.3  # the fill ran on many off-grid pixels
    assert torch.equal(rec.points, pts) and torch.equal(rec.conf, conf)
    dense = apply_sim3(align_prior_to_sfm(prior.points, sfm), prior.points)
    given = dense.clone()
    rec = refine_ggpt(prior, sfm, _wavy_net, cfg, dense=given)
    assert torch.equal(given, dense)  # a caller's input is never written into
    assert torch.equal(rec.points, pts) and torch.equal(rec.conf, conf)


def test_ggpt_never_holds_more_than_a_batch_of_chunks(toy, monkeypatch):
    _, prior, sfm = toy
    made: list[weakref.ref] = []
    lazy = ggpt_refiner.iter_inference_chunks

    def tracked(*args, **kwargs):
        for chunk in lazy(*args, **kwargs):
            made.append(weakref.ref(chunk))
            yield chunk

    alive = []

    def net(*inputs):
        gc.collect()
        alive.append(sum(r() is not None for r in made))
        return _wavy_net(*inputs)

    monkeypatch.setattr(ggpt_refiner, "iter_inference_chunks", tracked)
    cfg = GGPTRefineConfig(patches=PatchConfig(min_guidance=50, half_width_frac=0.1), max_batch_chunks=2)
    refine_ggpt(prior, sfm, net, cfg)
    assert len(made) > 6 and len(alive) >= 3
    assert max(alive) <= 3  # the batch of 2 and the chunk that opens the next one
