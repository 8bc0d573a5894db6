"""Ensemble of two matchers by the per-pixel smaller cycle error (supplementary C.1)."""

from __future__ import annotations

import torch
from torch import Tensor

from ggpt.types import Matches


def takes_second(first: Matches, second: Matches) -> Tensor:
    """(P, H, W) bool: where ``ensemble`` keeps ``second`` (strictly smaller cycle error)."""
    return second.cycle_error < first.cycle_error


def ensemble(first: Matches, second: Matches) -> Matches:
    """Per pixel, keep the correspondence whose cycle error is smaller (eq. 10-11 of the supplementary).

    Ties (both infinite, for example) keep ``first``. The returned cycle error is the chosen one,
    min(E1, E2), so the mask M of eq. (3) is the union of the two matchers' consistent matches.
    """
    if first.warp.shape != second.warp.shape or not torch.equal(first.pairs, second.pairs):
        raise ValueError(f"ensemble: the matches differ in pairs or shape, {tuple(first.warp.shape)} vs "
                         f"{tuple(second.warp.shape)}")
    take2 = takes_second(first, second)
    return Matches(
        pairs=first.pairs,
        warp=torch.where(take2[..., None], second.warp, first.warp),
        certainty=torch.where(take2, second.certainty, first.certainty),
        cycle_error=torch.where(take2, second.cycle_error, first.cycle_error),
        num_views=first.num_views,
    )
