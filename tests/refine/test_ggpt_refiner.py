import torch

from ggpt.refine.ggpt_refiner import OverlapAverage, iter_batches, make_training_sample, refine_ggpt
from ggpt.refine.patches import Chunk, PatchConfig
from ggpt.geometry.align import apply_sim3
from ggpt.refine.align import align_prior_to_sfm


def _identity_net(calls):
    def net(coords, is_guidance, link, has_link, offsets):
        calls.append(offsets.clone())
        return coords.clone(), torch.full((coords.shape[0],), 2.0)
    return net


def _link_net(coords, is_guidance, link, has_link, offsets):
    return torch.where(has_link[:, None], link, coords), torch.ones(coords.shape[0])


def test_average_overlaps_matches_a_loop():
    g = torch.Generator().manual_seed(0)
    chunks, preds, confs = [], [], []
    for _ in range(5):
        idx = torch.sort(torch.randperm(50, generator=g)[:20]).values
        chunks.append(Chunk(torch.zeros(3), 1.0, idx, torch.arange(0), 0))
        preds.append(torch.randn(20, 3, generator=g))
        confs.append(torch.rand(20, generator=g))
    acc = OverlapAverage(50)
    acc.add(chunks[:2], preds[:2], confs[:2])  # chunks arrive in batches
    acc.add(chunks[2:], preds[2:], confs[2:])
    mean, conf, count = acc.mean()
    assert all(torch.equal(a, b) for a, b in zip(acc.mean(10, 30), (mean[10:30], conf[10:30], count[10:30])))
    for p in range(50):
        hits = [(pr[(ch.dense_idx == p).nonzero()[0, 0]], cf[(ch.dense_idx == p).nonzero()[0, 0]])
                for ch, pr, cf in zip(chunks, preds, confs) if (ch.dense_idx == p).any()]
        assert count[p] == len(hits)
        if hits:
            assert torch.allclose(mean[p], torch.stack([h[0] for h in hits]).mean(0), atol=1e-6)
            assert torch.allclose(conf[p], torch.stack([h[1] for h in hits]).mean(), atol=1e-6)
        else:
            assert (mean[p] == 0).all()


def test_batch_chunks_respects_the_point_budget():
    chunks = [Chunk(torch.zeros(3), 1.0, torch.arange(n), torch.arange(0), 0) for n in (50, 60, 200, 10, 10)]
    groups = list(iter_batches(iter(chunks), max_points=120, max_chunks=2))
    assert [[c.num_points for c in gr] for gr in groups] == [[50, 60], [200], [10, 10]]


def test_identity_network_returns_the_aligned_prior(toy):
    gt, prior, sfm = toy
    calls = []
    cfg = PatchConfig(min_guidance=50)
    from ggpt.refine.ggpt_refiner import GGPTRefineConfig
    rec = refine_ggpt(prior, sfm, _identity_net(calls), GGPTRefineConfig(patches=cfg, max_batch_points=3000))
    aligned = apply_sim3(align_prior_to_sfm(prior.points, sfm), prior.points)
    assert len(calls) >= 1 and rec.method == "ggpt"
    assert torch.allclose(rec.points, aligned, atol=1e-5)
    assert ((rec.conf == 2.0) | (rec.conf == 0.0)).all() and (rec.conf == 2.0).any()
    calls.clear()
    rec = refine_ggpt(prior, sfm, _identity_net(calls), GGPTRefineConfig(patches=cfg, max_guidance=60))
    assert not calls and torch.equal(rec.points, aligned) and (rec.conf == 0).all()  # 60 < min_guidance: no chunk


def test_link_network_moves_linked_points_and_unreached_points_keep_the_prior(make_gt, make_sfm, make_prior):
    gt = make_gt()
    prior = make_prior(gt, [1.0, 1.05, 0.93])
    sfm = make_sfm(gt)
    n, h, w = gt.depths.shape
    # guidance only on view 0: views 1 and 2 drift away, and their far points are in no chunk
    sfm.guidance_mask[1:] = False
    sfm.guidance[1:] = 0
    sfm.points = gt.points()[0].reshape(-1, 3)
    from ggpt.refine.ggpt_refiner import GGPTRefineConfig
    cfg = GGPTRefineConfig(patches=PatchConfig(min_guidance=50, half_width_frac=0.05))
    rec = refine_ggpt(prior, sfm, _link_net, cfg)
    aligned = apply_sim3(align_prior_to_sfm(prior.points, sfm), prior.points)
    assert torch.allclose(rec.points[0], gt.points()[0], atol=1e-4)
    unreached = rec.conf == 0
    assert unreached.any()
    assert torch.equal(rec.points[unreached], aligned[unreached])


def test_make_training_sample_targets_are_gt_in_the_chunk_cube(make_gt, make_sfm, make_prior):
    gt = make_gt()
    prior = make_prior(gt, [1.0, 1.05, 0.93])
    sfm = make_sfm(gt)
    from ggpt.geometry.align import Sim3
    from ggpt.geometry.rotation import axis_angle_to_matrix
    metric = Sim3(3.0, axis_angle_to_matrix(torch.tensor([0.3, 0.0, 0.1])), torch.tensor([0.0, 5.0, 0.0]))
    gt_metric = apply_sim3(metric, gt.points())  # ground truth in another frame than X_s
    valid = torch.rand(gt.depths.shape) < 0.8
    s = make_training_sample(prior, sfm, gt_metric, valid, torch.Generator().manual_seed(0), PatchConfig(min_guidance=50))
    assert s is not None
    p = s.coords.shape[0]
    assert s.target.shape == (p, 3) and s.valid.shape == (p,) and s.is_guidance.shape == (p,)
    assert not s.valid[s.is_guidance].any() and s.valid.any()
    # full exact guidance: the linked positions are the targets themselves
    assert torch.allclose(s.target[s.valid], s.link[s.valid], atol=1e-4)
    assert (s.coords[~s.is_guidance] >= 0).all() and (s.coords[~s.is_guidance] <= 1).all()


def test_dense_stride_gives_off_grid_pixels_their_neighbours_displacement(make_gt, make_sfm, make_prior):
    from ggpt.refine.ggpt_refiner import GGPTRefineConfig, network_pixels

    gt = make_gt(h=40, w=48)
    prior = make_prior(gt, [1.0, 1.0, 1.0])
    sfm = make_sfm(gt)
    keep = torch.rand(gt.depths.shape) < 0.1
    sfm.guidance_mask = keep
    sfm.guidance = torch.where(keep[..., None], sfm.guidance, 0.0)
    seen = []

    def shift_net(coords, is_guidance, link, has_link, offsets):
        starts = [0] + offsets[:-1].tolist()
        seen.extend(int((~is_guidance[a:b]).sum()) for a, b in zip(starts, offsets.tolist()))
        return coords + torch.tensor([0.01, 0.0, 0.0]), torch.full((coords.shape[0],), 3.0)

    cfg = GGPTRefineConfig(patches=PatchConfig(min_guidance=50, half_width_frac=1.0), dense_stride=2)
    rec = refine_ggpt(prior, sfm, shift_net, cfg)
    proc = network_pixels(*keep.shape, 2)
    assert 0 < max(seen) <= int(proc.sum()) == proc.numel() // 4
    aligned = apply_sim3(align_prior_to_sfm(prior.points, sfm), prior.points)
    d = rec.points - aligned
    reached = rec.conf > 0
    assert reached[~proc].float().mean() > 0.9
    expected = d[proc & reached][0]
    assert torch.allclose(d[reached], expected.expand_as(d[reached]), atol=1e-5)
    assert torch.allclose(rec.conf[reached], torch.tensor(3.0))
