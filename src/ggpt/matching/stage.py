"""The matching stage: dense warps, certainties and cycle errors for all ordered pairs of views."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import torch

from ggpt.matching.base import build_matcher
from ggpt.matching.cycle import cycle_error
from ggpt.matching.default import DISMatcherConfig
from ggpt.matching.ensemble import ensemble
from ggpt.matching.prior_flow import prior_warps
from ggpt.types import Matches, Prior, ValidationError, Views

log = logging.getLogger(__name__)

UNMATCHED = -1.0  # warp value (x = y = -1, outside every image) of pairs that were not matched


@dataclass
class MatchConfig:
    """Options of ``match_views``.

    ``matcher`` names the backend (``default``, ``roma``, ``romav2``, ``ufm``); with ``second`` set,
    both run and are ensembled by the smaller cycle error (supplementary C.1, RoMa + UFM there).
    """

    matcher: str = "default"
    second: str | None = None
    min_overlap: float = 0.05  # pairs where fewer of view i's prior points land in view k are skipped
    device: str = "cpu"  # for learned matchers
    default: DISMatcherConfig = field(default_factory=DISMatcherConfig)
    roma_width: int = 1920  # RoMa upsampling width (supplementary C.1: full-HD inputs)
    ufm_model: str = "infinity1096/UFM-Refine"  # supplementary C.1


def match_views(views: Views, prior: Prior | None, config: MatchConfig | None = None) -> Matches:
    """Dense matches between all ordered pairs of views.

    Args:
        views: N images (N, H, W, 3) at working resolution.
        prior: the feed-forward prior at the same H, W; its projected points seed the default
            matcher and decide which pairs overlap. ``None`` matches every pair from scratch.
        config: which matcher(s) and options.
    Returns:
        Matches with warp (N, N, H, W, 2), certainty (N, N, H, W) and cycle error (N, N, H, W);
        for matchers with ``cycle_sigma_px`` the certainty includes exp(-E^2 / 2 sigma^2).
        Pairs that were not matched (and the diagonal) have certainty 0, cycle error inf and
        warp (-1, -1).
    """
    config = config or MatchConfig()
    if prior is not None and tuple(prior.points.shape[:3]) != (len(views), views.height, views.width):
        raise ValidationError(f"match_views: prior point maps {tuple(prior.points.shape[:3])} do not match "
                              f"views {(len(views), views.height, views.width)}")
    result = _match_all(views, prior, config.matcher, config)
    if config.second:
        result = ensemble(result, _match_all(views, prior, config.second, config))
    return result


def _match_all(views: Views, prior: Prior | None, name: str, config: MatchConfig) -> Matches:
    matcher = build_matcher(name, config)
    n, h, w = len(views), views.height, views.width
    warp = torch.full((n, n, h, w, 2), UNMATCHED)
    certainty = torch.zeros(n, n, h, w)
    for i in range(n):
        init, visible = prior_warps(prior, i) if prior is not None else (None, None)
        for k in range(n):
            if k == i:
                continue
            if visible is not None and visible[k].float().mean() < config.min_overlap:
                log.debug("matching: views %d -> %d overlap %.3f < %.3f, skipped", i, k,
                          float(visible[k].float().mean()), config.min_overlap)
                continue
            pair = matcher.match(views.images[i], views.images[k], None if init is None else init[k])
            if tuple(pair.warp.shape) != (h, w, 2):
                raise ValidationError(f"matcher {name!r} returned a warp of shape {tuple(pair.warp.shape)} for "
                                      f"views {i} -> {k}; expected {(h, w, 2)}")
            warp[i, k] = pair.warp.float().cpu()
            certainty[i, k] = pair.certainty.float().cpu().clamp(0.0, 1.0)
    err = cycle_error(warp)
    sigma = getattr(matcher, "cycle_sigma_px", None)
    if sigma:
        certainty = certainty * torch.exp(-0.5 * (err / sigma) ** 2)
    return Matches(warp=warp, certainty=certainty, cycle_error=err)
