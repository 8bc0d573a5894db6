import torch

from ggpt.geometry.align import Sim3, apply_sim3
from ggpt.geometry.rotation import axis_angle_to_matrix
from ggpt.refine.align import align_prior_to_sfm, robust_umeyama


def test_robust_umeyama_ignores_outliers():
    g = torch.Generator().manual_seed(0)
    src = torch.randn(2000, 3, generator=g)
    sim = Sim3(2.0, axis_angle_to_matrix(torch.tensor([0.1, 0.5, -0.2])), torch.tensor([1.0, 2.0, 3.0]))
    dst = apply_sim3(sim, src)
    dst[:300] += torch.randn(300, 3, generator=g) * 3
    est = robust_umeyama(src, dst)
    assert abs(est.scale - 2.0) < 1e-4
    assert torch.allclose(est.R, sim.R, atol=1e-4) and torch.allclose(est.t, sim.t, atol=1e-3)


def test_align_prior_to_sfm_recovers_the_global_similarity(make_gt, make_sfm, make_prior):
    gt = make_gt()
    prior = make_prior(gt, [1.0, 1.0, 1.0])
    sim = align_prior_to_sfm(prior.points, make_sfm(gt))
    assert (apply_sim3(sim, prior.points) - gt.points()).abs().max() < 1e-4
