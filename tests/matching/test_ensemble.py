import torch

from ggpt.matching.ensemble import ensemble
from ggpt.types import Matches


def test_ensemble_keeps_the_smaller_cycle_error_per_pixel():
    n, h, w = 2, 3, 4
    e1 = torch.rand(n, n, h, w) * 5
    e2 = torch.rand(n, n, h, w) * 5
    e1[0, 1, 0, 0] = e2[0, 1, 0, 0] = float("inf")  # tie: the first matcher's answer stays
    m1 = Matches(torch.zeros(n, n, h, w, 2), torch.full((n, n, h, w), 0.3), e1)
    m2 = Matches(torch.ones(n, n, h, w, 2), torch.full((n, n, h, w), 0.7), e2)
    out = ensemble(m1, m2)
    take2 = e2 < e1
    assert take2.any() and (~take2).any()
    assert torch.equal(out.cycle_error, torch.minimum(e1, e2))
    assert torch.equal(out.warp[..., 0], take2.float())
    assert torch.allclose(out.certainty, torch.where(take2, 0.7, 0.3))
    assert out.warp[0, 1, 0, 0, 0] == 0 and out.certainty[0, 1, 0, 0] == 0.3
