"""The one place that knows the order of the stages.

prior -> dense matching -> sparse BA + batched DLT (X_s, guidance) -> refinement -> outputs.
Each stage is a function of its inputs; this module only chains them, times them and writes
what the user gets.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ggpt.io.ply import write_ply
from ggpt.matching import MatchConfig, match_views
from ggpt.refine.api import refine
from ggpt.refine.baseline import BaselineConfig
from ggpt.sfm import SfMConfig, run_sfm
from ggpt.types import Matches, Prior, Reconstruction, SfMResult, Views

log = logging.getLogger(__name__)


@dataclass
class GroundingConfig:
    """When matching is run again from BA's cameras (see ``ground``)."""

    max_rounds: int = 2
    rematch_px: float = 2.0  # held-out error of the starting cameras above which matching starts again ...
    # ... when at most this share (percent) of the pixels got X_s: with more, a second round added coverage, not
    # better cameras (docs/decisions.md#second-grounding-round)
    rematch_max_coverage: float = 15.0
    # a later round rejected for one of these checks contradicts the earlier one: the prior's cameras are kept
    # (docs/decisions.md#contradicting-rounds)
    contradicting_checks: tuple[str, ...] = ("trust_region", "focal", "view_error", "sparse_veto")


@dataclass
class PipelineConfig:
    """How to run the whole chain; each stage's defaults are the paper's."""

    match: MatchConfig = field(default_factory=MatchConfig)
    sfm: SfMConfig = field(default_factory=SfMConfig)
    refine: str = "baseline"  # "prior", "baseline", "ggpt" or "ggpt_baseline"
    checkpoint: str | None = None  # GGPT weights for the GGPT refiners
    grounding: GroundingConfig = field(default_factory=GroundingConfig)


@dataclass
class Grounding:
    """Matches and the SfM result of the last round, and what each round did."""

    matches: Matches
    sfm: SfMResult
    rounds: list[dict]
    timings: dict[str, float]


def ground(views: Views, prior: Prior, match: MatchConfig | None = None, sfm: SfMConfig | None = None,
           config: GroundingConfig | None = None) -> Grounding:
    """Dense matching and SfM, repeated from BA's cameras while they were far from where they started.

    The dense flows start from the prior's warps and only find matches within a few pixels of
    them; a prior's pixel error grows with the focal length (1.5 degrees is about 10 px at a 65
    degree field of view, 30-70 px at 15-30), so at narrow fields of view few matches survive.
    Those few are right, and BA on them, once the held-out test accepts it, gives better cameras
    and X_s. When the starting cameras were more than ``rematch_px`` off on held-out tracks,
    matching starts again from the prior refined under that X_s (``grounded_start``). A round whose BA is
    not accepted ends the loop and keeps its starting (the last accepted) cameras, with its own
    matches and X_s, which started closer than the round before. A round whose X_s already covers
    more than ``rematch_max_coverage`` percent of the pixels is the last (another round would add
    coverage, not better cameras, at the full matching cost). A later
    round's BA is held to the trust region around the prior's cameras, not around its start.

    Memory (bytes) for N views of H x W pixels, P matched ordered pairs (about 1.2 k N with k
    partners a view and the default union rule, 1.05 k N with ``MatchConfig.pair_degree =
    "bounded"``, all N (N - 1) up to 8 views) and M = 2048 N BA tracks: the matches 16 PHW, the
    third-view check 2 PHW while it runs, the M_BA / M_DLT masks 2 PHW, the views, prior and
    guidance about 45 NHW, the BA and held-out tracks about 30 MN while they are chained, and one
    view's DLT tracks at a time. At width 518 (HW = 2e5) with k = 6 (P about 7 N): 4 MB a pair
    and 9 MB a view, about 40 N MB, plus 0.06 N^2 MB of tracks (0.6 GB at 100 views).

    Returns:
        Grounding; ``timings`` has ``time_matching_s`` and ``time_sfm_s`` summed over the rounds
        and ``grounding_rounds``; ``sfm.ba_report`` is the last round's and ``ba_converged`` says
        whether any round's BA was accepted and no later round contradicted it
        (``GroundingConfig.contradicting_checks``; then the prior's cameras are kept).
    """
    match, sfm, config = match or MatchConfig(), sfm or SfMConfig(), config or GroundingConfig()
    start, rounds = prior, []
    timings = {"time_matching_s": 0.0, "time_sfm_s": 0.0}
    for r in range(config.max_rounds):
        t0 = time.perf_counter()
        latest = matches = None  # a round's matches are not needed once the next one starts: free them first
        matches = match_views(views, start, match)
        t1 = time.perf_counter()
        res = run_sfm(views, start, matches, sfm, origin=prior.cameras if r else None)
        timings["time_matching_s"] += t1 - t0
        timings["time_sfm_s"] += time.perf_counter() - t1
        rep = res.ba_report
        rounds.append({"round": r, "ba_decision": rep.get("ba_decision"), "ba_reason": rep.get("ba_reason"),
                       "heldout_start_px": rep.get("heldout_prior_px"), "heldout_ba_px": rep.get("heldout_ba_px"),
                       "ba_rotation_change_deg": rep.get("ba_rotation_change_deg"),
                       "ba_depth_relief": rep.get("ba_depth_relief")})
        contradicted = bool(r) and rep.get("ba_decision") == "rejected" \
            and rep.get("ba_failed_check") in config.contradicting_checks
        if contradicted:
            log.warning("grounding: round %d's BA contradicts round %d's (%s); keeping the prior's cameras",
                        r + 1, r, rep.get("ba_reason"))
            t2 = time.perf_counter()
            res = run_sfm(views, prior, matches, replace(sfm, run_ba=False))  # X_s on the prior's cameras
            timings["time_sfm_s"] += time.perf_counter() - t2
            res.ba_report = {**rep, "ba_decision": "rejected", "ba_contradicted": True,
                             "ba_reason": f"round {r + 1} contradicts round {r}: {rep.get('ba_reason')}; "
                                          "keeping the prior's cameras"}
            rounds[-1]["reverted_to_prior"] = True
        latest = (matches, res)  # a later round starts from accepted cameras and keeps them if its BA is not
        coverage = float(res.guidance_mask.float().mean() * 100)
        rounds[-1]["xs_pixel_coverage"] = coverage
        if contradicted or not res.ba_converged or not rep.get("heldout_prior_px", 0.0) > config.rematch_px \
                or coverage > config.rematch_max_coverage:
            break
        log.info("grounding: BA moved the cameras %.3g px -> %.3g px on held-out tracks and X_s covers %.3g %% "
                 "of the pixels; matching again from them", rep["heldout_prior_px"], rep["heldout_ba_px"], coverage)
        start = grounded_start(prior, res)
    matches, res = latest
    res.ba_converged = any(x["ba_decision"] == "accepted" for x in rounds) \
        and not rounds[-1].get("reverted_to_prior", False)
    res.ba_report = {**res.ba_report, "grounding_rounds": rounds}
    timings["grounding_rounds"] = len(rounds)
    timings["matched_pairs"] = matched_pairs(matches)
    return Grounding(matches, res, rounds, timings)


def matched_pairs(matches: Matches) -> int:
    """Ordered pairs of views the matcher was run on."""
    return len(matches.pairs)


def grounded_start(prior: Prior, sfm: SfMResult) -> Prior:
    """The next round's start: the prior refined under X_s by the classical baseline, on BA's cameras.

    Putting the prior's depth maps on BA's cameras is not enough: at wide baselines and narrow
    fields of view the prior's depth errors alone move the warps by several pixels; the baseline
    refinement under X_s brings them to 1-2 px (docs/decisions.md#grounded-start).
    """
    # the unweighted field, as measured for the grounding table: the start follows X_s all the way
    rec = refine(prior, sfm, method="baseline", config=BaselineConfig(precision=False))
    return Prior(rec.points, prior.conf, rec.cameras, source=prior.source)


@dataclass
class PipelineResult:
    prior: Prior
    sfm: SfMResult
    reconstruction: Reconstruction
    timings: dict[str, float]


def reconstruct(views: Views, prior: Prior, config: PipelineConfig | None = None) -> PipelineResult:
    """Ground a feed-forward prior in geometry and refine it.

    Args:
        views: N images at working resolution.
        prior: the feed-forward prediction at the same resolution.
    Returns:
        the SfM result (cameras after BA, X_s) and the refined reconstruction, with timings.
    """
    config = config or PipelineConfig()
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    log.info("matching %d views (%s)", len(views), config.match.matcher)
    grounding = ground(views, prior, config.match, config.sfm, config.grounding)
    sfm = grounding.sfm
    del grounding.matches
    timings.update(grounding.timings)
    log.info("SfM: %d points, BA %s", len(sfm.points), "converged" if sfm.ba_converged else "kept the prior's cameras")
    t2 = time.perf_counter()
    rec = refine(prior, sfm, method=config.refine, checkpoint=config.checkpoint, colors=views.images)
    timings["time_refine_s"] = time.perf_counter() - t2
    timings["time_total_s"] = time.perf_counter() - t0
    return PipelineResult(prior, sfm, rec, timings)


def write_outputs(result: PipelineResult, views: Views, out: str | Path) -> dict[str, Path]:
    """Write the dense cloud and depth maps, plus the SfM outputs of ``ggpt sfm`` (X_s PLY, COLMAP
    model in ``sparse/``, guidance, summary), into ``out``."""
    from ggpt.geometry.camera import transform_points
    from ggpt.io.sfm import write_sfm

    out = Path(out)
    rec = result.reconstruction
    write_sfm(out, result.sfm, [f"{n}.png" for n in views.names], views.original_sizes, extra=result.timings)
    paths = {
        "dense": write_ply(out / "dense.ply", rec.points.reshape(-1, 3).numpy(), rec.colors.reshape(-1, 3).numpy(),
                           {"confidence": rec.conf.reshape(-1).numpy()}),
        "sparse": out / "sfm_points.ply",
        "colmap": out / "sparse",
        "guidance": out / "guidance.npz",
    }
    n, h, w, _ = rec.points.shape
    depth = transform_points(rec.cameras.extrinsics, rec.points.reshape(n, -1, 3))[..., 2].reshape(n, h, w)
    np.savez_compressed(out / "depths.npz", depth=depth.numpy(), extrinsics=rec.cameras.extrinsics.numpy(),
                        intrinsics=rec.cameras.intrinsics.numpy(), names=np.array(views.names))
    paths["depths"] = out / "depths.npz"
    return paths
