import torch

from ggpt.geometry.align import apply_sim3, umeyama
from ggpt.refine.synthetic_sfm import SyntheticSfMConfig, synthetic_sfm
from ggpt.types import Views


def test_synthetic_xs_is_noisy_gt_in_the_prior_frame(make_gt, make_prior):
    gt = make_gt(n=3, h=48, w=64)
    prior = make_prior(gt, [1.0, 1.0, 1.0])
    g = torch.Generator().manual_seed(0)
    views = Views(torch.rand(3, 48, 64, 3, generator=g), ["a", "b", "c"], [(64, 48)] * 3)
    cfg = SyntheticSfMConfig(points_per_view=300, outlier_ratio=0.0)
    sfm = synthetic_sfm(gt, prior, views, cfg)
    assert 0 < sfm.points.shape[0] <= 900
    # back in the metric frame, X_s is within a few noise sigmas of the ground-truth surface
    to_metric = umeyama(prior.points.reshape(-1, 3), gt.points().reshape(-1, 3))
    mask = sfm.guidance_mask
    err = (apply_sim3(to_metric, sfm.guidance[mask]) - gt.points()[mask]).norm(dim=-1)
    assert err.median() < 0.02 and err.median() > 0.001
    # every observation's view sees the point: at least the anchor view, and >= 2 views on average
    assert sfm.obs_point.numel() >= 2 * sfm.points.shape[0] * 0.9
