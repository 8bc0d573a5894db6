import torch

from ggpt.refine.baseline import BaselineConfig, refine_baseline, residual_field


def test_similarity_and_per_view_scale_are_fixed_exactly(toy):
    gt, prior, sfm = toy
    before = (prior.points - gt.points()).norm(dim=-1).max()
    rec = refine_baseline(prior, sfm)
    assert before > 0.1
    assert (rec.points - gt.points()).norm(dim=-1).max() < 1e-4
    assert rec.method == "baseline" and rec.cameras is sfm.cameras


def _warped(make_gt, make_sfm, make_prior, noise: float = 0.0):
    """A prior bent by a smooth 3 cm warp; X_s at a random 10 % of pixels, with Gaussian noise."""
    gt = make_gt(h=48, w=64)
    pts = gt.points()
    warp = 0.03 * torch.sin(pts[..., :1] * 2.0) * torch.tensor([0.0, 0.0, 1.0])
    prior = make_prior(gt, [1.0, 1.0, 1.0])
    from ggpt.geometry.align import umeyama, apply_sim3
    sim = umeyama(pts.reshape(-1, 3), prior.points.reshape(-1, 3))
    prior.points = apply_sim3(sim, pts + warp)
    sfm = make_sfm(gt)
    g = torch.Generator().manual_seed(0)
    keep = torch.rand(gt.depths.shape, generator=g) < 0.1
    sfm.guidance_mask = keep
    noisy = sfm.guidance + noise * torch.randn(sfm.guidance.shape, generator=g)
    sfm.guidance = torch.where(keep[..., None], noisy, 0.0)
    err0 = (apply_sim3(umeyama(prior.points.reshape(-1, 3), pts.reshape(-1, 3)), prior.points) - pts).norm(dim=-1)
    return prior, sfm, pts, err0


def test_sparse_exact_guidance_with_a_smooth_warp_gets_closer(make_gt, make_sfm, make_prior):
    prior, sfm, pts, err0 = _warped(make_gt, make_sfm, make_prior)
    for cfg in (BaselineConfig(per_view=False, prior_weight=0.05), BaselineConfig(prior_weight=0.05)):
        err = (refine_baseline(prior, sfm, cfg).points - pts).norm(dim=-1)
        assert err.mean() < 0.3 * err0.mean()
    # the default λ trusts a few links less: with exact links it still takes most of the warp out
    err = (refine_baseline(prior, sfm).points - pts).norm(dim=-1)
    assert err.mean() < 0.8 * err0.mean()


def test_noisy_guidance_is_trusted_less_by_the_default_weight(make_gt, make_sfm, make_prior):
    # links as noisy as the warp is large (X_s's error on real scenes is of the prior's order):
    # a field that follows a few links fully copies their noise, the default λ averages it out
    prior, sfm, pts, err0 = _warped(make_gt, make_sfm, make_prior, noise=0.03)
    err_trusting = (refine_baseline(prior, sfm, BaselineConfig(prior_weight=0.05)).points - pts).norm(dim=-1)
    err_default = (refine_baseline(prior, sfm).points - pts).norm(dim=-1)
    assert err_default.mean() < 0.9 * err_trusting.mean()


def test_far_from_guidance_keeps_the_aligned_prior_and_outliers_are_dropped():
    g = torch.Generator().manual_seed(0)
    src = torch.rand(5000, 3, generator=g)
    res = torch.full((5000, 3), 0.01)
    res[:10] = 1.0  # outlying links
    query = torch.cat([src[:50] + 0.001, torch.tensor([[10.0, 10.0, 10.0]])])
    field, share = residual_field(query, src, res, sigma=0.1, config=BaselineConfig(knn=8, prior_weight=0.05))
    assert torch.allclose(field[-1], torch.zeros(3)) and share[-1] == 0
    assert (field[:50] - 0.01).abs().max() < 0.001  # the first 10 sit on outlying links
