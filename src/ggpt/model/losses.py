"""GGPT training objective (paper eq. 11-13): L = L_conf + λ_id L_id.

L_conf is the heteroscedastic confidence-weighted regression c ||x̂ - x_GT|| - α log c,
averaged over the supervised points (the paper sums over X_d ∪ X_s; the caller
chooses, e.g. dense points with valid ground truth). L_id = mean ||x̂ - x_{d->s}||
over dense points with a guidance link. Means instead of sums keep the scale
independent of the chunk size.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor


@dataclass
class LossConfig:
    alpha: float = 0.2  # α, weight of -log c
    lambda_id: float = 1.0  # λ_id, weight of the identity term


@dataclass
class LossTerms:
    """Scalar loss tensors; ``total`` is the one to back-propagate."""

    total: Tensor
    conf: Tensor
    identity: Tensor


def confidence_loss(x_hat: Tensor, conf: Tensor, x_gt: Tensor, supervised: Tensor, alpha: float = 0.2) -> Tensor:
    """Mean of c ||x̂ - x_GT|| - α log c over the supervised points.

    Args:
        x_hat: (P, 3) predictions.
        conf: (P,) confidences c >= 1.
        x_gt: (P, 3) ground truth, pre-aligned to X_s; read only where ``supervised``.
        supervised: (P,) bool, points with ground truth to regress.
        alpha: α.
    Returns:
        () scalar.
    """
    if not bool(supervised.any()):
        raise ValueError("confidence_loss: no supervised points in the batch")
    gt = x_gt[supervised]
    if not torch.isfinite(gt).all():
        raise ValueError("confidence_loss: ground truth is non-finite at supervised points")
    c = conf[supervised]
    err = torch.linalg.vector_norm(x_hat[supervised] - gt, dim=1)
    return (c * err - alpha * torch.log(c)).mean()


def identity_loss(x_hat: Tensor, link: Tensor, has_link: Tensor) -> Tensor:
    """Mean ||x̂ - x_{d->s}|| over linked dense points; zero when there are none.

    Args:
        x_hat: (P, 3) predictions.
        link: (P, 3) x_{d->s}; read only where ``has_link``.
        has_link: (P,) bool.
    Returns:
        () scalar.
    """
    if not bool(has_link.any()):
        return x_hat.sum() * 0.0
    return torch.linalg.vector_norm(x_hat[has_link] - link[has_link], dim=1).mean()


def ggpt_loss(x_hat: Tensor, conf: Tensor, x_gt: Tensor, supervised: Tensor, link: Tensor, has_link: Tensor,
              config: LossConfig | None = None) -> LossTerms:
    """L_conf + λ_id L_id for a batch of chunks (shapes as in ``confidence_loss`` and ``identity_loss``)."""
    cfg = config or LossConfig()
    conf_term = confidence_loss(x_hat, conf, x_gt, supervised, cfg.alpha)
    id_term = identity_loss(x_hat, link, has_link)
    return LossTerms(conf_term + cfg.lambda_id * id_term, conf_term, id_term)
