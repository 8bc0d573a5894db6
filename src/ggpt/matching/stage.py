"""The matching stage: dense warps, certainties and cycle errors for all ordered pairs of views."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
import torch

from ggpt.matching.base import build_matcher, expand_matchers
from ggpt.matching.cycle import cycle_error, transitive_support
from ggpt.matching.default import FlowMatcherConfig, farneback_config
from ggpt.matching.ensemble import ensemble, takes_second
from ggpt.matching.prior_flow import prior_warps
from ggpt.matching.sparse import PairCorrection, SparseConfig, consistent_matches, correct_warp, extract_features
from ggpt.types import Matches, Prior, ValidationError, Views

log = logging.getLogger(__name__)

UNMATCHED = -1.0  # warp value (x = y = -1, outside every image) of pairs that were not matched


@dataclass
class MatchConfig:
    """Options of ``match_views``.

    ``matcher`` names the backend (``default`` = ``dis`` + ``farneback``, or ``roma``, ``romav2``,
    ``ufm``); with ``second`` set, both run and are ensembled by the smaller cycle error
    (supplementary C.1, RoMa + UFM there).

    The classical matchers return a photometric certainty only; the stage multiplies it by
    exp(-E^2 / 2 sigma^2), E the cycle error, with sigma = ``cycle_sigma_px`` where a path through
    a third view confirms the match to ``support_px`` and ``cycle_sigma_alone_px`` where none does
    (with two views there is no third view, and ``cycle_sigma_pair_px`` applies everywhere). The
    sigmas and the matchers' ``certainty_power`` were chosen on the ``dev`` synthetic split (``ggpt
    synth benchmark --split dev``: 91.2 % precision at 35.9 % coverage with 8 views; 86.9 / 31.1 for
    pairs of its views, against 82.1 / 40.4 with sigma 0.9), never on the evaluation splits.
    """

    matcher: str = "default"
    second: str | None = None
    min_overlap: float = 0.05  # pairs where fewer of view i's prior points land in view k are skipped
    pairs: str = "auto"  # "auto": each view to its ``partners`` best views by prior co-visibility; "all"
    partners: int = 8  # k of "auto"; with N <= k + 1 views "auto" matches every pair
    device: str = "cpu"  # for learned matchers
    cycle_sigma_px: float = 0.9
    cycle_sigma_alone_px: float = 0.15
    cycle_sigma_pair_px: float = 0.4  # two views only
    support_px: float = 1.5
    support_views: int = 6  # third views tried per pair (the most overlapping ones)
    sparse_init: bool = False  # correct the prior's starting warps by sparse matches (ggpt.matching.sparse)
    sparse: SparseConfig = field(default_factory=SparseConfig)
    dis: FlowMatcherConfig = field(default_factory=FlowMatcherConfig)
    farneback: FlowMatcherConfig = field(default_factory=farneback_config)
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
        where a classical matcher won, the certainty includes the cycle and third-view evidence
        (see ``MatchConfig``).
        Pairs that were not matched (and the diagonal) have certainty 0, cycle error inf and
        warp (-1, -1).
    """
    config = config or MatchConfig()
    if prior is not None and tuple(prior.points.shape[:3]) != (len(views), views.height, views.width):
        raise ValidationError(f"match_views: prior point maps {tuple(prior.points.shape[:3])} do not match "
                              f"views {(len(views), views.height, views.width)}")
    names = [m for name in (config.matcher, config.second) if name for m in expand_matchers(name)]
    (result, weighted), *others = _match_all(views, prior, names, config)
    for other, other_weighted in others:
        weighted = torch.where(takes_second(result, other), other_weighted, weighted)
        result = ensemble(result, other)
    if weighted.any():
        result = _consistency_weighting(result, weighted, config)
    return result


def _consistency_weighting(m: Matches, weighted, config: MatchConfig) -> Matches:
    """C <- C * exp(-E^2 / 2 sigma^2) where ``weighted``; sigma by third-view support (``MatchConfig``)."""
    if len(m) < 3:
        sigma = torch.full_like(m.cycle_error, config.cycle_sigma_pair_px)
    else:
        support = transitive_support(m.warp, m.cycle_error, config.support_px, config.support_views)
        sigma = torch.where(support, config.cycle_sigma_px, config.cycle_sigma_alone_px)
    factor = torch.exp(-0.5 * (m.cycle_error / sigma) ** 2)
    return Matches(warp=m.warp, certainty=torch.where(weighted, m.certainty * factor, m.certainty),
                   cycle_error=m.cycle_error)


def _match_all(views: Views, prior: Prior | None, names: list[str], config: MatchConfig):
    """Each matcher over all overlapping ordered pairs, from one initial warp per pair.

    Returns:
        per matcher: Matches and, per pixel, whether the stage weights it.
    """
    matchers = [build_matcher(name, config) for name in names]
    n, h, w = len(views), views.height, views.width
    warps = [torch.full((n, n, h, w, 2), UNMATCHED) for _ in names]
    certainties = [torch.zeros(n, n, h, w) for _ in names]
    starts = InitialWarps(views, prior, config) if prior is not None else None
    for i in range(n):
        init, visible = starts.for_view(i) if starts is not None else (None, None)
        for k in range(n):
            if k == i:
                continue
            if visible is not None and visible[k].float().mean() < config.min_overlap:
                log.debug("matching: views %d -> %d overlap %.3f < %.3f, skipped", i, k,
                          float(visible[k].float().mean()), config.min_overlap)
                continue
            for name, matcher, warp, certainty in zip(names, matchers, warps, certainties):
                pair = matcher.match(views.images[i], views.images[k], None if init is None else init[k])
                if tuple(pair.warp.shape) != (h, w, 2):
                    raise ValidationError(f"matcher {name!r} returned a warp of shape {tuple(pair.warp.shape)} "
                                          f"for views {i} -> {k}; expected {(h, w, 2)}")
                warp[i, k] = pair.warp.float().cpu()
                certainty[i, k] = pair.certainty.float().cpu().clamp(0.0, 1.0)
    if starts is not None and starts.features is not None:
        log.info("matching: %s", starts.summary())
    out = []
    for matcher, warp, certainty in zip(matchers, warps, certainties):
        weighted = torch.full((n, n, h, w), bool(getattr(matcher, "consistency_weighting", False)))
        out.append((Matches(warp=warp, certainty=certainty, cycle_error=cycle_error(warp)), weighted))
    return out


class InitialWarps:
    """The starting warp of every pair: the prior's, corrected by sparse matches (``ggpt.matching.sparse``).

    Sparse matches are computed once per unordered pair; ``corrections`` records per ordered pair
    how its start was made.
    """

    def __init__(self, views: Views, prior: Prior, config: MatchConfig) -> None:
        self.views, self.prior, self.config = views, prior, config
        self.features = extract_features(views.gray(), config.sparse) if config.sparse_init else None
        self._pairs: dict[tuple[int, int], tuple] = {}
        self.corrections: dict[tuple[int, int], PairCorrection] = {}

    def for_view(self, i: int):
        """warp (N, H, W, 2) and visible (N, H, W) from view i (``prior_warps``), corrected where possible."""
        init, visible = prior_warps(self.prior, i)
        if self.features is None:
            return init, visible
        cams = self.prior.cameras
        for k in range(len(self.views)):
            if k == i or visible[k].float().mean() < self.config.min_overlap:
                continue
            pa, pb = self._matches(i, k)
            c = correct_warp(self.prior.points[i], cams.extrinsics[k], cams.intrinsics[k], init[k], pa, pb,
                             self.config.sparse)
            init[k] = c.warp
            self.corrections[(i, k)] = c
        return init, visible

    def _matches(self, i: int, k: int):
        key = (min(i, k), max(i, k))
        if key not in self._pairs:
            self._pairs[key] = consistent_matches(self.features[key[0]], self.features[key[1]], self.config.sparse)
        pa, pb = self._pairs[key]
        return (pa, pb) if i == key[0] else (pb, pa)

    def summary(self) -> str:
        c = list(self.corrections.values())
        fixed = [x for x in c if x.method != "prior"]
        shift = float(np.median([x.median_shift_px for x in fixed])) if fixed else 0.0
        return (f"{len(fixed)} of {len(c)} pair starts corrected by sparse matches "
                f"(median shift {shift:.1f} px, median {np.median([x.matches for x in c]) if c else 0:.0f} matches)")
