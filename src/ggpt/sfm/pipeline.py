"""The SfM stage: masks -> anchors -> sparse BA -> batched DLT -> filters -> guidance maps."""

from __future__ import annotations

import functools
import logging
import math
import time
from dataclasses import dataclass, field, replace

import torch
from torch import Tensor

from ggpt.sfm.acceptance import AcceptanceConfig, accept_ba, sparse_evidence
from ggpt.sfm.anchors import AnchorConfig, held_out_pixels, saliency, select_anchors
from ggpt.sfm.bundle_adjustment import BAConfig, bundle_adjust, field_of_view_deg, weak_views
from ggpt.sfm.guidance import guidance_maps
from ggpt.sfm.learned_tracks import evidence_from_tracks, join_tracks, merge_tracks, sample_points, split_held_out
from ggpt.sfm.masks import MaskConfig, match_masks
from ggpt.sfm.tracks import Tracks, chain_tracks, tracks_from_anchors, view_tracks
from ggpt.sfm.triangulation import DLTConfig, filter_points, triangulate_dlt
from ggpt.types import Cameras, Matches, Prior, SfMResult, ValidationError, Views

log = logging.getLogger(__name__)


@dataclass
class SfMConfig:
    """Everything the SfM stage can be told; defaults are the paper's."""

    masks: MaskConfig = field(default_factory=MaskConfig)
    anchors: AnchorConfig = field(default_factory=AnchorConfig)
    ba: BAConfig = field(default_factory=BAConfig)
    dlt: DLTConfig = field(default_factory=DLTConfig)
    acceptance: AcceptanceConfig = field(default_factory=AcceptanceConfig)
    run_ba: bool = True  # False: triangulate with the prior's cameras
    min_view_matches: int = 1  # a view with fewer M_DLT matches to all others (both ways) is left out
    chain_hops: int = 1  # BA tracks are extended through their views' onward matches this many times
    chain_agree_px: float = 1.5  # proposals of one view reached along several chains must agree this well
    heldout_per_view: int = 256  # trusted non-anchor pixels per view held out of BA to judge it by
    min_view_observations: int = 50  # a view with fewer multi-view BA observations keeps its prior pose ...
    min_view_cells: int = 4  # ... or with observations in fewer cells of a 4 x 4 grid
    # with many views, views the acceptance test blames are held at the prior's poses and BA runs again (at most
    # ba_retries times, max_held_back of the views, from retry_min_views on): one bad view should not cost all
    ba_retries: int = 2
    retry_min_views: int = 12
    max_held_back: float = 0.25
    # with this depth relief ((q90 - q10) / q50 of the anchors' depths) BA is well posed: focal refined, wider
    # trust region; on shallow smooth objects the focal trades with pose (docs/decisions.md#depth-relief-gate)
    deep_min_relief: float = 0.4
    # ... and only at fields of view at least this wide: narrower, the focal trades with the distance to the
    # scene (docs/decisions.md#narrow-field-of-view)
    focal_min_fov_deg: float = 40.0
    # where only the relief fixes the focal, refine it under a Gaussian prior of this relative std (0: fixed);
    # off: real windows gain, synthetic shallow splits lose (docs/decisions.md#shallow-focal-prior)
    shallow_focal_prior: float = 0.0
    # the acceptance test's sparse evidence covers every pair up to this many views, beyond it the matched pairs:
    # a view with few selected partners may have sparse matches elsewhere (docs/decisions.md#evidence-pairs)
    evidence_all_pairs_up_to: int = 32
    learned_anchors: str | None = None  # learned matcher whose multi-view tracks join BA's anchors (None: off)
    learned_heldout_every: int = 5  # every k-th learned track is held out: the acceptance test's evidence
    # learned matches only between views whose prior optical axes are at most this far apart: opposite sides of
    # a symmetric body match each other's mirror image (docs/learned-matching.md#prior-guided-tracks)
    learned_max_pair_angle_deg: float = 60.0
    # ... and within this view angle of the prior's epipolar line, before MAGSAC (0: no band)
    learned_band_deg: float = 2.0
    # a learned track's BA point: "dlt" (triangulated under the round's cameras) or "prior" (its anchor's prior
    # point, which a ring prior puts tens of pixels off the other views' matches)
    learned_start: str = "dlt"


def excluded_views(matches: Matches, m_dlt: Tensor, min_matches: int = 1) -> list[int]:
    """Views with fewer than ``min_matches`` trusted matches to any other view, in either direction.

    Args:
        matches: the matched pairs; m_dlt: (P, H, W) bool.
    """
    counts = m_dlt.flatten(1).sum(1)  # (P,) matches i -> k
    per_view = torch.zeros(len(matches), dtype=torch.long)
    per_view.index_add_(0, matches.pairs[:, 0], counts)
    per_view.index_add_(0, matches.pairs[:, 1], counts)
    return [i for i in range(len(per_view)) if int(per_view[i]) < min_matches]


def _check_inputs(views: Views, prior: Prior, matches: Matches) -> None:
    n, h, w = len(views), views.height, views.width
    shapes = {"views": (len(views), views.height, views.width), "prior": tuple(prior.points.shape[:3]),
              "matches": (len(matches), matches.height, matches.width)}
    if any(s != (n, h, w) for s in shapes.values()):
        raise ValidationError("run_sfm: views, prior and matches disagree on (N, H, W): "
                              + ", ".join(f"{k} {v}" for k, v in shapes.items()))


def run_sfm(views: Views, prior: Prior, matches: Matches, config: SfMConfig = SfMConfig(),
            origin: Cameras | None = None) -> SfMResult:
    """Refine the prior's cameras by sparse BA and triangulate every trusted match.

    Args:
        views: N images at working resolution (for saliency and point colours).
        prior: the feed-forward prediction (cameras and points initialise BA).
        matches: dense matches of the selected pairs at the same resolution.
        origin: the cameras BA's trust region is measured from (``accept_ba``; default the
            prior's): a later grounding round passes the feed-forward prediction's.
    Returns:
        SfMResult with the BA cameras, X_s, its observations, guidance maps and timings
        (``time_masks_s``, ``time_anchors_s``, ``time_ba_s``, ``time_dlt_s``, ``time_guidance_s``,
        ``time_total_s``).
    """
    _check_inputs(views, prior, matches)
    timings: dict[str, float] = {}
    t_start = clock = time.perf_counter()

    def lap(name: str) -> None:
        nonlocal clock
        now = time.perf_counter()
        timings[f"time_{name}_s"] = now - clock
        clock = now

    m_ba, m_dlt = match_masks(matches, config.masks)
    excluded = excluded_views(matches, m_dlt, config.min_view_matches)
    if excluded:
        log.warning("views %s have no trusted matches to any other view; they keep the prior's cameras and "
                    "are left out of BA and DLT", [views.names[i] for i in excluded])
        out = torch.zeros(len(views), dtype=torch.bool)
        out[excluded] = True
        touched = out[matches.pairs[:, 0]] | out[matches.pairs[:, 1]]
        for m in (m_ba, m_dlt):
            m[touched] = False
    included = [i for i in range(len(views)) if i not in excluded]
    lap("masks")

    cameras, report = prior.cameras, {"ba_decision": "skipped", "ba_reason": "BA not run"}
    if config.run_ba and len(included) >= 2:
        cameras, report = _adjust(views, prior, matches, m_ba, included, config, origin)
    elif config.run_ba:
        report["ba_reason"] = f"only {len(included)} view(s) with trusted matches"
    lap("ba")
    timings["time_anchors_s"] = report.pop("time_anchors_s", 0.0)  # anchors and tracks, part of BA's lap
    timings["time_ba_s"] -= timings["time_anchors_s"]
    points, colors, obs_point, obs_view, obs_pixel = triangulate_views(views, matches, m_dlt, included,
                                                                       cameras, config.dlt)
    lap("dlt")
    guidance, mask = guidance_maps(points, obs_point, obs_view, cameras)
    lap("guidance")
    timings["time_total_s"] = time.perf_counter() - t_start
    return SfMResult(cameras, points, colors, obs_point, obs_view, obs_pixel, guidance, mask,
                     excluded_views=excluded, ba_converged=report["ba_decision"] == "accepted", timings=timings,
                     ba_report=report)


def _adjust(views: Views, prior: Prior, matches: Matches, m_ba: Tensor, included: list[int],
            config: SfMConfig, origin: Cameras | None = None) -> tuple[Cameras, dict]:
    """Anchors, tracks, BA and its held-out acceptance test: the cameras to use and what happened.

    The report holds ``ba_decision`` ("accepted", "rejected" or "failed"), ``ba_reason``, the track
    statistics (``ba_tracks``, ``ba_obs_per_track``), the held views and the held-out errors.
    """
    t0 = time.perf_counter()
    eligible = matches.per_view_any(m_ba)  # (N, H, W): the anchor view plus >= 1 other
    anchor_view, anchor_pixel = select_anchors(saliency(views.gray(), config.anchors.saliency), eligible,
                                               config.anchors)
    tracks = _tracks(matches, m_ba, anchor_view, anchor_pixel, config)
    held_view, held_pixel = held_out_pixels(eligible, anchor_view, anchor_pixel, config.heldout_per_view)
    heldout = _tracks(matches, m_ba, held_view, held_pixel, config)
    learned = _learned_tracks(views, prior.cameras, matches, included, config)
    learned_evidence, report = None, {}
    if learned is not None:
        in_ba, out_ba = split_held_out(learned, config.learned_heldout_every)
        report.update(ba_learned_tracks=len(in_ba), ba_learned_obs_per_track=float(in_ba.num_views.float().mean())
                      if len(in_ba) else float("nan"))
        n_dense = len(tracks)
        tracks, heldout = merge_tracks(tracks, in_ba), merge_tracks(heldout, out_ba)
        learned_evidence = evidence_from_tracks(out_ba, included)
    t_tracks = time.perf_counter() - t0
    weak = weak_views(tracks, included, views.width, views.height, config.min_view_observations,
                      config.min_view_cells)
    in_ba = [i for i in included if i not in weak]
    vis = tracks.visible[:, included]
    used = vis.sum(1) >= 2
    report = {**report, "ba_tracks": int(used.sum()),
              "ba_obs_per_track": float(vis[used].sum(1).float().mean()) if bool(used.any()) else float("nan"),
              "ba_weak_views": weak, "time_anchors_s": t_tracks}
    if len(in_ba) < 2:
        return prior.cameras, {**report, "ba_decision": "failed",
                               "ba_reason": f"only {len(in_ba)} view(s) constrained well enough to adjust"}
    init = prior.points[anchor_view, anchor_pixel[:, 1], anchor_pixel[:, 0]]
    relief = depth_relief(init, anchor_view, prior.cameras, included)
    if learned is not None:
        init = torch.cat([init, _learned_start(prior, tracks.subset(torch.arange(n_dense, len(tracks))),
                                               config.learned_start)])
    report["ba_depth_relief"] = relief
    free, why = focal_is_free(prior.cameras, included, relief, config)
    sigma = shallow_focal_prior(prior.cameras, included, relief, config)
    if sigma > 0:
        free, why = True, f"regularised (prior {sigma:g} of its value; depth relief {relief:.3g} < {config.deep_min_relief:g})"
    ba_config, acceptance = replace(config.ba, refine_focal=free, focal_prior=sigma), config.acceptance
    if relief >= config.deep_min_relief:  # a deep surface: BA is well posed, its trust region wider
        acceptance = replace(acceptance, max_rotation_change_deg=max(acceptance.max_rotation_change_deg,
                                                                     acceptance.max_rotation_change_deep_deg))
    ba = bundle_adjust(prior.cameras, init, tracks, included, ba_config, held=weak)
    log.info("BA: %d tracks, %d observations, cost %.4g -> %.4g in %d iterations (%s); focal %s", ba.num_tracks,
             ba.num_observations, ba.initial_cost, ba.final_cost, ba.iterations, ba.message or "solved", why)
    report.update(ba_iterations=ba.iterations, ba_refine_focal=free, ba_focal_prior=sigma, ba_focal=why)
    if not ba.converged:
        return prior.cameras, {**report, "ba_decision": "failed", "ba_reason": ba.message}
    @functools.cache  # once for every acceptance test of this stage, retries included
    def evidence():
        if learned_evidence is not None and config.acceptance.evidence_matcher == config.learned_anchors:
            return learned_evidence  # held out of BA, so independent of it
        return sparse_evidence(views.images, included, _evidence_pairs(matches, included, config),
                               config.acceptance.evidence_matcher)

    accepted, reason, numbers = accept_ba(heldout, prior.cameras, ba.cameras, included, acceptance,
                                          evidence=evidence, origin=origin, held=weak)
    held_back: list[int] = []
    for _ in range(config.ba_retries if len(included) >= config.retry_min_views else 0):
        blamed = [v for v in numbers.get("blamed_views", []) if v not in weak and v not in held_back]
        if accepted or not blamed or len(held_back) + len(blamed) > config.max_held_back * len(included):
            break
        held_back += blamed
        log.info("BA rejected (%s); adjusting again with views %s held at the prior's poses", reason, blamed)
        retry = bundle_adjust(prior.cameras, init, tracks, included, ba_config, held=sorted(weak + held_back))
        if not retry.converged:
            break
        ba = retry
        accepted, reason, numbers = accept_ba(heldout, prior.cameras, ba.cameras, included, acceptance,
                                              evidence=evidence, origin=origin, held=sorted(weak + held_back))
    report["ba_held_back_views"] = held_back
    report.update(numbers)
    if accepted and held_back:
        reason += f"; views {held_back} kept the prior's poses"
    if not accepted:
        log.warning("bundle adjustment rejected (%s); keeping the prior's cameras", reason)
        return prior.cameras, {**report, "ba_decision": "rejected", "ba_reason": reason}
    log.info("BA accepted: %s", reason)
    return ba.cameras, {**report, "ba_decision": "accepted", "ba_reason": reason}


def _learned_tracks(views: Views, cameras: Cameras, matches: Matches, included: list[int],
                    config: SfMConfig) -> Tracks | None:
    """Tracks of the learned matcher ``config.learned_anchors`` over the included views (None: off),
    from the pairs and within the band around the prior's epipolar geometry that ``config`` allows."""
    if not config.learned_anchors:
        return None
    from ggpt.matching.learned import verified_matches
    from ggpt.sfm.acceptance import symmetric_epipolar_distance
    from ggpt.sfm.triangulation import fundamental_matrices

    axes = cameras.R[:, 2].double()  # optical axes in the world frame
    limit = math.cos(math.radians(config.learned_max_pair_angle_deg))
    pairs = [(a, b) for a, b in _evidence_pairs(matches, included, config) if float(axes[a] @ axes[b]) >= limit]
    keep = None
    if config.learned_band_deg > 0:
        F = fundamental_matrices(cameras)
        band = math.tan(math.radians(config.learned_band_deg))

        def keep(a: int, b: int, pa, pb) -> Tensor:
            d = symmetric_epipolar_distance(torch.from_numpy(pa).double(), torch.from_numpy(pb).double(), F[a, b])
            return d <= band * float(cameras.intrinsics[[a, b], 0, 0].double().mean())
    found = verified_matches(views.images, pairs, config.learned_anchors, keep=keep)
    return join_tracks(found, len(views))


def _learned_start(prior: Prior, tracks: Tracks, how: str) -> Tensor:
    """(M, 3) BA starting points of learned tracks: the prior's point at the anchor, or ("dlt") the
    tracks triangulated under the prior's cameras where that succeeds in front of them."""
    start = sample_points(prior.points, tracks)
    if how == "prior" or not len(tracks):
        return start
    if how != "dlt":
        raise ValidationError(f"SfMConfig.learned_start: {how!r} is not 'prior' or 'dlt'")
    from ggpt.sfm.triangulation import reprojection_errors

    proj = prior.cameras.proj.double()
    X = triangulate_dlt(tracks.pixels.double(), tracks.visible, proj, dtype=torch.float64)
    ok = torch.isfinite(X).all(1)
    _, z = reprojection_errors(torch.where(ok[:, None], X, torch.zeros_like(X)), tracks.pixels.double(),
                               tracks.visible, proj)
    ok &= ((z > 0) | ~tracks.visible).all(1)
    return torch.where(ok[:, None], X.to(start.dtype), start)


def _evidence_pairs(matches: Matches, included: list[int], config: SfMConfig) -> list[tuple[int, int]]:
    """The pairs (a < b) sparse evidence is matched on: all of ``included`` up to
    ``config.evidence_all_pairs_up_to`` views, else the dense matcher's pairs."""
    if len(included) > config.evidence_all_pairs_up_to:
        selected = _unordered(matches, included)
        if selected is not None:
            return selected
    return [(a, b) for i, a in enumerate(included) for b in included[i + 1:]]


def focal_is_free(cameras: Cameras, views: list[int], relief: float, config: SfMConfig) -> tuple[bool, str]:
    """Whether BA may refine the focal length of ``views``, and why (the one place this is decided).

    Free only where it is observable: the caller allows it (``config.ba.refine_focal``; False for
    known intrinsics), the field of view is at least ``config.focal_min_fov_deg`` and the tracked
    surface has a depth relief of at least ``config.deep_min_relief`` (NaN counts as shallow).
    """
    if not config.ba.refine_focal:
        return False, "fixed (given)"
    fov = field_of_view_deg(cameras, views)
    if not fov >= config.focal_min_fov_deg:
        return False, f"fixed (field of view {fov:.3g} deg < {config.focal_min_fov_deg:g})"
    if not relief >= config.deep_min_relief:
        return False, f"fixed (depth relief {relief:.3g} < {config.deep_min_relief:g})"
    return True, f"refined (field of view {fov:.3g} deg, depth relief {relief:.3g})"


def shallow_focal_prior(cameras: Cameras, views: list[int], relief: float, config: SfMConfig) -> float:
    """The relative std of the prior BA puts on the focal where only the depth relief keeps it
    from being refined (``config.shallow_focal_prior``), else 0: where the focal is free, or fixed
    because the caller gave it or the field of view is too narrow (``focal_is_free`` decides those)."""
    if config.shallow_focal_prior <= 0 or relief >= config.deep_min_relief:
        return 0.0
    free_but_for_the_relief, _ = focal_is_free(cameras, views, math.inf, config)
    return float(config.shallow_focal_prior) if free_but_for_the_relief else 0.0


def depth_relief(points: Tensor, view: Tensor, cameras: Cameras, views: list[int]) -> float:
    """How deep the tracked surface is: the median over ``views`` of (q90 - q10) / q50 of the depths
    of the points anchored in each view, in that view's camera (NaN where no view has 10 in front).

    Args:
        points: (M, 3) world points; view: (M,) the view each was anchored in.
    """
    from ggpt.geometry.camera import transform_points

    out = []
    for v in views:
        z = transform_points(cameras.extrinsics[v], points[view == v])[:, 2]
        z = z[torch.isfinite(z) & (z > 0)]
        if len(z) >= 10:
            q10, q50, q90 = torch.quantile(z.double(), torch.tensor([0.1, 0.5, 0.9], dtype=torch.float64)).tolist()
            out.append((q90 - q10) / q50)
    return float(torch.tensor(out).median()) if out else float("nan")


def _was_selected(matches: Matches) -> bool:
    """Whether a pair selection left candidate pairs unmatched (more than ``all_pairs_up_to`` views)."""
    return matches.selection is not None and not getattr(matches.selection, "all_pairs", True)


def _unordered(matches: Matches, views: list[int]) -> list[tuple[int, int]] | None:
    """The matched pairs (a, b), a < b, of ``views``; None (every pair) when no pair selection happened."""
    if not _was_selected(matches):
        return None
    keep = set(views)
    return sorted({(min(i, k), max(i, k)) for i, k in matches.pairs.tolist() if i in keep and k in keep})


def _tracks(matches: Matches, mask: Tensor, view: Tensor, pixel: Tensor, config: SfMConfig) -> Tracks:
    tracks = tracks_from_anchors(matches, mask, view, pixel)
    return chain_tracks(tracks, matches, mask, config.chain_hops, config.chain_agree_px) if config.chain_hops \
        else tracks


def _chain_beyond(tr: Tracks, local: list[int], matches: Matches, mask: Tensor, agree_px: float):
    """An anchor view's tracks extended by one chained hop to the views its partners were matched to
    and it was not (``chain_tracks``).

    Pair selection leaves out most wide baselines, and those are where far surfaces meet the 3 deg
    angle filter; the hop brings them back without matching more pairs (docs/decisions.md#chained-tracks).
    """
    extra = sorted({k for j in local[1:] for k in matches.outgoing(j)[0]} - set(local))
    if not extra:
        return tr, local
    m, e = len(tr), len(extra)
    pixels = torch.cat([tr.pixels, torch.full((m, e, 2), -1.0, dtype=tr.pixels.dtype)], 1)
    visible = torch.cat([tr.visible, torch.zeros(m, e, dtype=torch.bool)], 1)
    targets = torch.cat([torch.zeros(len(local), dtype=torch.bool), torch.ones(e, dtype=torch.bool)])
    wide = local + extra
    out = chain_tracks(Tracks(pixels, visible, tr.anchor_view, tr.anchor_pixel), matches, mask, 1, agree_px,
                       views=wide, targets=targets)
    return out, wide


def triangulate_views(views: Views, matches: Matches, m_dlt: Tensor, included: list[int], cameras: Cameras,
                      config: DLTConfig = DLTConfig()) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """Triangulate the tracks anchored at every M_DLT pixel of the included views and filter them.

    Each anchor view is one batch over the views it was matched to (``view_tracks``) and, after a
    pair selection, the views those were matched to (``_chain_beyond``), so the work per track
    grows with its number of partners, not with N; memory peaks at one view's tracks (H W (L 33 +
    24) bytes for L views reached, the chaining's sums included) plus the kept points.

    Returns:
        points (M, 3), colors (M, 3), obs_point (K,), obs_view (K,), obs_pixel (K, 2).
    """
    out: list[tuple[Tensor, ...]] = []
    offset = 0
    keep_views = torch.zeros(len(views), dtype=torch.bool)
    keep_views[included] = True
    selected = _was_selected(matches)
    for i in included if len(included) >= 2 else []:
        tr, local = view_tracks(matches, m_dlt, i)
        for _ in range(config.chain_hops if selected else 0):  # every candidate pair matched: tracks as they were
            tr, local = _chain_beyond(tr, local, matches, m_dlt, config.chain_agree_px)
        inc = keep_views[local]
        tr = Tracks(tr.pixels, tr.visible & inc[None], tr.anchor_view, tr.anchor_pixel)
        cams = cameras.subset(local)
        X = triangulate_dlt(tr.pixels, tr.visible, cams.proj, chunk_size=config.chunk_size)
        keep = filter_points(X, tr.pixels, tr.visible, tr.anchor_view, cams, config)
        tr, X = tr.subset(keep), X[keep]
        j, k = torch.nonzero(tr.visible, as_tuple=True)
        col = views.images[i, tr.anchor_pixel[:, 1], tr.anchor_pixel[:, 0]]
        out.append((X, col, j + offset, torch.tensor(local)[k], tr.pixels[j, k]))
        offset += len(X)
    if not out:
        z = torch.zeros(0, dtype=torch.long)
        return torch.zeros(0, 3), torch.zeros(0, 3), z, z.clone(), torch.zeros(0, 2)
    return tuple(torch.cat(parts) for parts in zip(*out))  # type: ignore[return-value]
