"""The baseline's error model: X_s's links weighed by their rays' angle against the prior's error."""

import math

import numpy as np
import torch

from ggpt.refine.baseline import (BaselineConfig, error_model, fit_error_model, link_uncertainty, refine_baseline,
                                  residual_field)
from ggpt.sfm.guidance import link_pixels
from ggpt.types import SfMResult


def view0_sfm(gt, third_view_every: int = 0):
    """X_s = the ground truth of view 0's pixels, each seen by views 0 and 1, and by view 2 for every
    ``third_view_every``-th point; linked in view 0 only."""
    pts = gt.points()[0].reshape(-1, 3)
    m = len(pts)
    obs_point, obs_view = [], []
    for p in range(m):
        views = [0, 1] + ([2] if third_view_every and p % third_view_every == 0 else [])
        obs_point += [p] * len(views)
        obs_view += views
    obs_point, obs_view = torch.tensor(obs_point), torch.tensor(obs_view)
    px, _ = link_pixels(pts, obs_point, obs_view, gt.cameras)
    n, h, w = gt.depths.shape
    guidance = torch.zeros(n, h, w, 3)
    guidance[0] = gt.points()[0]
    mask = torch.zeros(n, h, w, dtype=torch.bool)
    mask[0] = True
    return SfMResult(gt.cameras, pts.clone(), torch.full((m, 3), 0.5), obs_point, obs_view, px.float(), guidance, mask)


def slow_link_uncertainty(sfm):
    """One point at a time: q^2 = 1 / (f sin theta)^2, theta twice the largest angle of a ray to the mean ray,
    averaged over the points whose rounded projection lands on a pixel."""
    cams = sfm.cameras
    n, h, w = sfm.guidance_mask.shape
    total, count = torch.zeros(n, h, w, dtype=torch.float64), torch.zeros(n, h, w, dtype=torch.float64)
    for p in range(len(sfm.points)):
        sel = (sfm.obs_point == p).nonzero()[:, 0]
        x = sfm.points[p].double()
        rays = []
        for k in sel.tolist():
            v = int(sfm.obs_view[k])
            e = cams.extrinsics[v].double()
            c = -e[:3, :3].T @ e[:3, 3]
            rays.append((x - c) / (x - c).norm())
        mean = torch.stack(rays).sum(0)
        mean = mean / mean.norm()
        theta = 2 * max(math.acos(float(torch.clamp(r @ mean, -1, 1))) for r in rays)
        for k in sel.tolist():
            v = int(sfm.obs_view[k])
            e, K = cams.extrinsics[v].double(), cams.intrinsics[v].double()
            xc = e[:3, :3] @ x + e[:3, 3]
            uv = K @ xc
            u, vv = round(float(uv[0] / uv[2])), round(float(uv[1] / uv[2]))
            if xc[2] > 0 and 0 <= u < w and 0 <= vv < h:
                f = float(K[0, 0])
                total[v, vv, u] += 1.0 / (f * max(math.sin(theta), 1e-3)) ** 2
                count[v, vv, u] += 1
    return (total / count.clamp_min(1)).sqrt().float()


def test_link_uncertainty_matches_its_slow_twin_and_two_rays_give_their_angle(make_gt):
    gt = make_gt(n=3, h=6, w=8)
    sfm = view0_sfm(gt, third_view_every=2)
    fast, slow = link_uncertainty(sfm), slow_link_uncertainty(sfm)
    assert torch.allclose(fast, slow, rtol=1e-4, atol=1e-9)
    # with two rays theta is the angle between them
    pts = sfm.points[1]
    c = [-(gt.cameras.extrinsics[v, :3, :3].T @ gt.cameras.extrinsics[v, :3, 3]) for v in (0, 1)]
    r0, r1 = ((pts - ci) / (pts - ci).norm() for ci in c)
    theta = math.acos(float(r0 @ r1))
    f = float(gt.cameras.intrinsics[0, 0, 0])
    px, _ = link_pixels(pts[None], torch.tensor([0]), torch.tensor([0]), gt.cameras)
    assert math.isclose(float(fast[0, px[0, 1], px[0, 0]]), 1 / (f * math.sin(theta)), rel_tol=1e-4)


def test_the_fit_recovers_the_two_variances():
    g = torch.Generator().manual_seed(0)
    q = torch.rand(100_000, generator=g) * 0.03 + 0.002
    beta, alpha = 4e-6, 0.25
    r = torch.randn(100_000, 3, generator=g) * (beta + alpha * q**2).sqrt()[:, None]
    got_beta, got_alpha = fit_error_model(r, q)
    assert math.isclose(got_beta, beta, rel_tol=0.15) and math.isclose(got_alpha, alpha, rel_tol=0.1)


def test_a_prior_below_the_bins_resolution_is_bounded_by_the_best_triangulated_bin():
    g = torch.Generator().manual_seed(1)
    q = torch.rand(50_000, generator=g) * 0.03 + 0.002
    alpha = 0.25
    r = torch.randn(50_000, 3, generator=g) * (alpha * q**2).sqrt()[:, None]  # the prior exact: X_s's error only
    got_beta, got_alpha = fit_error_model(r, q)
    lowest = q.argsort()[:5_000]  # the first of ten q-quantile bins, by a full sort
    bound = float(np.median((r[lowest].double() ** 2).sum(1).numpy())) / 2.366
    assert math.isclose(got_beta, bound, rel_tol=1e-6) and math.isclose(got_alpha, alpha, rel_tol=0.1)
    assert got_beta < 0.25 * alpha * float(q.median()) ** 2  # below X_s's typical link: the prior counts more


def slow_precision_field(query, src, res, var, var_prior, sigma, config):
    """The weighted field of one query at a time, over its k nearest links by a full sort (no outlier step)."""
    out, shares = [], []
    for q, vp in zip(query, var_prior):
        d = (src - q).norm(dim=1)
        idx = d.argsort()[:config.knn]
        w = torch.exp(-0.5 * (d[idx] / sigma) ** 2).double()
        p = 1.0 / var[idx].double()
        mean = (w * p) @ res[idx].double() / (w * p).sum()
        pbar = (w * p).sum() / w.sum()
        share = w.sum() / (w.sum() + config.prior_weight) * pbar * vp / (pbar * vp + 1)
        out.append(mean * share)
        shares.append(share)
    return torch.stack(out).float(), torch.stack(shares).float()


def test_the_weighted_field_matches_its_slow_twin():
    g = torch.Generator().manual_seed(1)
    src = torch.rand(400, 3, generator=g)
    res = 0.01 * torch.randn(400, 3, generator=g)
    var = torch.rand(400, generator=g) * 1e-4 + 1e-6
    query = torch.rand(50, 3, generator=g)
    var_prior = torch.rand(50, generator=g) * 1e-4
    config = BaselineConfig(knn=8, trim_mad=1e9)  # no link is dropped as an outlier
    field, share = residual_field(query, src, res, 0.1, config, var, var_prior)
    slow_field, slow_share = slow_precision_field(query, src, res, var, var_prior, 0.1, config)
    assert torch.allclose(field, slow_field, atol=1e-6) and torch.allclose(share, slow_share, atol=1e-5)
    # exact links (tiny variance) give the unweighted field
    plain = residual_field(query, src, res, 0.1, config)
    exact = residual_field(query, src, res, 0.1, config, torch.full((400,), 1e-20), var_prior + 1e-3)
    assert torch.allclose(plain[0], exact[0], atol=1e-6)


def test_noisy_links_count_less_and_an_exact_prior_is_kept():
    """A smooth correction seen by precise links (1 mm) and noisy ones (2 cm): the weighted field follows the
    precise ones; where the prior's own variance is tiny it keeps the prior."""
    g = torch.Generator().manual_seed(3)
    src = torch.rand(4000, 3, generator=g)
    truth = lambda x: 0.01 * torch.sin(3 * x)
    noisy = torch.arange(4000) % 2 == 1
    sd = torch.where(noisy, 0.02, 0.001)
    res = truth(src) + torch.randn(4000, 3, generator=g) * sd[:, None]
    query = torch.rand(300, 3, generator=g) * 0.8 + 0.1
    config = BaselineConfig(knn=24)
    plain, _ = residual_field(query, src, res, 0.05, config)
    weighted, _ = residual_field(query, src, res, 0.05, config, sd**2, torch.full((300,), 1e-4))
    err = lambda f: float((f - truth(query)).norm(dim=1).median())
    assert err(weighted) < 0.5 * err(plain)
    kept, share = residual_field(query, src, res, 0.05, config, sd**2, torch.full((300,), 1e-12))
    assert float(share.max()) < 1e-3 and float(kept.abs().max()) < 1e-4


def test_no_model_where_the_prior_agrees_with_x_s(toy):
    gt, prior, sfm = toy
    assert error_model(gt.points(), sfm) is None  # no disagreement: nothing to weigh, links count as exact
    weighted = refine_baseline(prior, sfm, BaselineConfig(precision=True)).points
    assert torch.equal(weighted, refine_baseline(prior, sfm, BaselineConfig(precision=False)).points)
