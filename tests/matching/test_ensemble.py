import torch

from ggpt.matching.ensemble import ensemble
from ggpt.types import Matches


def test_ensemble_keeps_the_smaller_cycle_error_per_pixel():
    p, h, w = 2, 3, 4
    pairs = torch.tensor([[0, 1], [1, 0]])
    e1 = torch.rand(p, h, w) * 5
    e2 = torch.rand(p, h, w) * 5
    e1[0, 0, 0] = e2[0, 0, 0] = float("inf")  # tie: the first matcher's answer stays
    m1 = Matches(pairs, torch.zeros(p, h, w, 2), torch.full((p, h, w), 0.3), e1, 2)
    m2 = Matches(pairs, torch.ones(p, h, w, 2), torch.full((p, h, w), 0.7), e2, 2)
    out = ensemble(m1, m2)
    take2 = e2 < e1
    assert take2.any() and (~take2).any()
    assert torch.equal(out.cycle_error, torch.minimum(e1, e2))
    assert torch.equal(out.warp[..., 0], take2.float())
    assert torch.allclose(out.certainty, torch.where(take2, 0.7, 0.3))
    assert out.warp[0, 0, 0, 0] == 0 and out.certainty[0, 0, 0] == 0.3
