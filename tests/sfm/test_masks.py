import torch

from ggpt.sfm.masks import MaskConfig, cycle_mask, match_masks
from ggpt.types import Matches


def _matches(n=2, h=3, w=4):
    warp = torch.zeros(n, n, h, w, 2)
    return Matches.from_dense(warp, torch.zeros(n, n, h, w), torch.zeros(n, n, h, w))  # pair 0 is (0, 1)


def test_thresholds_are_strict_and_combined():
    m = _matches()
    m.cycle_error[0] = torch.tensor([[0.0, 3.9, 4.0, 5.0]] * 3)
    m.certainty[0] = torch.tensor([[0.7, 0.7, 0.7, 0.7], [0.6, 0.6, 0.6, 0.6], [0.1, 0.2, 0.9, 0.9]])
    m_ba, m_dlt = match_masks(m, MaskConfig())
    expect_cycle = torch.tensor([True, True, False, False])
    assert torch.equal(m_ba[0, 0], expect_cycle)
    assert not m_ba[0, 1].any()  # C = 0.6 is not > 0.6
    assert torch.equal(m_dlt[0, 1], expect_cycle)
    assert torch.equal(m_dlt[0, 2], torch.tensor([False, True, False, False]))  # C = 0.1 is not > 0.1


def test_outside_and_nan_are_never_trusted():
    m = _matches()
    m.certainty[:] = 1.0
    m.warp[0, 0, 0] = torch.tensor([-0.6, 1.0])  # left of the image
    m.warp[0, 0, 1] = torch.tensor([1.0, 2.6])  # below (H = 3)
    m.warp[0, 0, 2] = torch.tensor([float("nan"), 1.0])
    m.cycle_error[0, 1, 0] = float("inf")
    mask = cycle_mask(m)
    assert m.pairs.tolist() == [[0, 1], [1, 0]]  # a view is never matched to itself
    assert not mask[0, 0, :3].any() and mask[0, 0, 3]
    assert not mask[0, 1, 0] and mask[0, 1, 1]
