import torch

from ggpt.refine.baseline import BaselineConfig, refine_baseline, residual_field


def test_similarity_and_per_view_scale_are_fixed_exactly(toy):
    gt, prior, sfm = toy
    before = (prior.points - gt.points()).norm(dim=-1).max()
    rec = refine_baseline(prior, sfm)
    assert before > 0.1
    assert (rec.points - gt.points()).norm(dim=-1).max() < 1e-4
    assert rec.method == "baseline" and rec.cameras is sfm.cameras


def test_sparse_guidance_with_a_smooth_warp_gets_closer(make_gt, make_sfm, make_prior):
    gt = make_gt(h=48, w=64)
    pts = gt.points()
    warp = 0.03 * torch.sin(pts[..., :1] * 2.0) * torch.tensor([0.0, 0.0, 1.0])
    prior = make_prior(gt, [1.0, 1.0, 1.0])
    from ggpt.geometry.align import umeyama, apply_sim3
    sim = umeyama(pts.reshape(-1, 3), prior.points.reshape(-1, 3))
    prior.points = apply_sim3(sim, pts + warp)
    sfm = make_sfm(gt)
    keep = torch.rand(gt.depths.shape) < 0.1
    sfm.guidance_mask = keep
    sfm.guidance = torch.where(keep[..., None], sfm.guidance, 0.0)
    err0 = (apply_sim3(umeyama(prior.points.reshape(-1, 3), pts.reshape(-1, 3)), prior.points) - pts).norm(dim=-1)
    for cfg in (BaselineConfig(per_view=False), BaselineConfig()):
        err = (refine_baseline(prior, sfm, cfg).points - pts).norm(dim=-1)
        assert err.mean() < 0.3 * err0.mean()


def test_far_from_guidance_keeps_the_aligned_prior_and_outliers_are_dropped():
    g = torch.Generator().manual_seed(0)
    src = torch.rand(5000, 3, generator=g)
    res = torch.full((5000, 3), 0.01)
    res[:10] = 1.0  # outlying links
    query = torch.cat([src[:50] + 0.001, torch.tensor([[10.0, 10.0, 10.0]])])
    field, share = residual_field(query, src, res, sigma=0.1, config=BaselineConfig(knn=8))
    assert torch.allclose(field[-1], torch.zeros(3)) and share[-1] == 0
    assert (field[:50] - 0.01).abs().max() < 0.001  # the first 10 sit on outlying links
