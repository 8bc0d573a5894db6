"""GGPT losses against hand-computed values."""

import math

import pytest
import torch

from ggpt.model.losses import LossConfig, confidence_loss, ggpt_loss, identity_loss


def test_confidence_loss_hand_computed():
    x_hat = torch.tensor([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [5.0, 5.0, 5.0]])
    x_gt = torch.tensor([[3.0, 4.0, 0.0], [1.0, 0.0, 0.0], [float("nan")] * 3])
    conf = torch.tensor([2.0, 1.0, 7.0])
    supervised = torch.tensor([True, True, False])
    expected = ((2.0 * 5.0 - 0.2 * math.log(2.0)) + (0.0 - 0.2 * math.log(1.0))) / 2
    assert confidence_loss(x_hat, conf, x_gt, supervised, alpha=0.2).item() == pytest.approx(expected)


def test_identity_loss_over_linked_points_only():
    x_hat = torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, 1.0], [9.0, 9.0, 9.0]])
    link = torch.tensor([[0.0, 0.0, 2.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    has_link = torch.tensor([True, True, False])
    assert identity_loss(x_hat, link, has_link).item() == pytest.approx(1.5)
    assert identity_loss(x_hat, link, torch.zeros(3, dtype=torch.bool)).item() == 0.0


def test_total_combines_terms_and_optimum_confidence_is_alpha_over_error():
    x_hat = torch.tensor([[0.0, 0.0, 0.0]])
    x_gt = torch.tensor([[0.0, 0.0, 0.1]])
    link = torch.tensor([[0.0, 0.3, 0.0]])
    ones = torch.ones(1, dtype=torch.bool)
    terms = ggpt_loss(x_hat, torch.tensor([1.5]), x_gt, ones, link, ones, LossConfig(alpha=0.2, lambda_id=2.0))
    assert terms.total.item() == pytest.approx(terms.conf.item() + 2.0 * 0.3)
    c = torch.linspace(1.0, 4.0, 301)
    losses = torch.stack([confidence_loss(x_hat, ci[None], x_gt, ones, alpha=0.2) for ci in c])
    assert c[losses.argmin()].item() == pytest.approx(0.2 / 0.1, abs=0.02)


def test_empty_or_bad_supervision_fails():
    x = torch.zeros(2, 3)
    with pytest.raises(ValueError, match="no supervised"):
        confidence_loss(x, torch.ones(2), x, torch.zeros(2, dtype=torch.bool))
    with pytest.raises(ValueError, match="non-finite"):
        confidence_loss(x, torch.ones(2), torch.full((2, 3), float("nan")), torch.ones(2, dtype=torch.bool))
