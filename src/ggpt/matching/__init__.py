"""Dense matching: T (N, N, H, W, 2), certainty C and cycle error E between all ordered view pairs.

``match_views(views, prior, MatchConfig(...))`` is the stage. Matchers are chosen by name:
``default`` (weights-free: prior-initialised DIS and Farneback optical flow, ensembled; CPU), its
members ``dis`` and ``farneback``, and the optional learned
adapters ``roma``, ``romav2`` (package ``romatch``) and ``ufm`` (package ``uniflowmatch``).
"""

from ggpt.matching import default as _default  # noqa: F401  (registers "dis", "farneback")
from ggpt.matching import roma as _roma  # noqa: F401  (registers "roma", "romav2")
from ggpt.matching import ufm as _ufm  # noqa: F401  (registers "ufm")
from ggpt.matching.base import Matcher, PairMatch, available_matchers, build_matcher, register_matcher
from ggpt.matching.cycle import cycle_error, sample_bilinear
from ggpt.matching.default import FlowMatcher, FlowMatcherConfig
from ggpt.matching.ensemble import ensemble
from ggpt.matching.prior_flow import prior_warps
from ggpt.matching.stage import MatchConfig, match_views

__all__ = [
    "Matcher", "PairMatch", "available_matchers", "build_matcher", "register_matcher",
    "cycle_error", "sample_bilinear", "FlowMatcher", "FlowMatcherConfig", "ensemble", "prior_warps",
    "MatchConfig", "match_views",
]
