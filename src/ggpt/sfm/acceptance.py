"""Whether bundle adjustment made the cameras better, judged on matches it never saw.

BA's own cost falling says only that the optimiser moved: with two-view tracks, a free shared
focal length and a narrow field of view the problem is near-degenerate, and BA started from the
exact cameras drifted 4.6 degrees away at a lower cost. So the SfM stage holds out a sample of
trusted tracks, triangulates each with the cameras under test (multi-view DLT) and measures how
far the point reprojects from its observations. Cameras that agree with the images better make
that error smaller; BA is accepted only when it makes the error clearly smaller than the prior's
cameras do, overall and in no view much larger, and when it stays within a trust region around
the prior (``AcceptanceConfig``).

A move beyond the trust region is not always wrong: a feed-forward prior can be more than 10
degrees off on a real capture. Held-out tracks cannot tell, since they come from the same dense
matcher as BA's (a coherent bias of the flows fits a wrong geometry as well as the right one),
so such a move needs independent evidence: SIFT matches under a fundamental-matrix check (no
prior, no flow), whose epipolar distances must fall under BA's cameras in every view of a pair
that turned that far (``confirm_move``). The same matches veto any BA that they say made a view
worse (``sparse_veto``): on a smooth object the dense matches share a bias that held-out tracks
cannot see.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Callable

import torch
from torch import Tensor

from ggpt.eval.metrics import relative_pose_errors
from ggpt.sfm.tracks import Tracks
from ggpt.sfm.triangulation import reprojection_errors, triangulate_dlt
from ggpt.types import Cameras


@dataclass
class AcceptanceConfig:
    """When BA's cameras replace the prior's."""

    min_tracks: int = 20  # held-out tracks needed to judge at all (fewer: BA is not accepted)
    # a trust region around the prior: held-out tracks share the dense matcher's bias, which can fit a wrong
    # geometry as well as the right one (docs/decisions.md#trust-region)
    max_rotation_change_deg: float = 6.0  # largest change of any relative rotation without sparse evidence
    # ... where the tracked surface has depth relief BA is well posed, and a prior more than 6 deg off must be
    # allowed to turn (docs/decisions.md#trust-region-on-deep-surfaces)
    max_rotation_change_deep_deg: float = 10.0
    max_focal_change: float = 0.10  # largest relative change of a focal length
    # beyond max_rotation_change_deg, up to this, a move needs independent sparse matches in every view of a
    # pair that turned that far: their epipolar distance must fall (docs/decisions.md#confirmed-turns)
    confirmed_rotation_change_deg: float = 30.0
    confirm_min_matches: int = 30
    confirm_gain: float = 0.25
    confirm_px: float = 1.0
    # the sparse matches have the last word: no view with confirm_min_matches of them may see their median
    # epipolar distance grow beyond veto_ratio x the prior's + veto_slack_px (docs/decisions.md#sparse-veto)
    veto_by_sparse: bool = True
    veto_ratio: float = 1.25
    veto_slack_px: float = 0.25
    evidence_matcher: str = "sift"  # the independent sparse matches: "sift" or a learned matcher
    min_gain: float = 0.1  # the median held-out error must fall by at least this fraction
    view_ratio: float = 2.0  # ... and no view's median error may grow beyond ratio x prior + slack
    view_slack_px: float = 0.5


@dataclass
class HeldOutError:
    """Reprojection error of held-out tracks under one set of cameras.

    Attributes:
        per_track: (M,) mean reprojection error (px) of each usable track (NaN if it failed).
        per_view: (N,) median error of the observations in each view, each point triangulated from
            its other views (NaN where no track has two others).
    """

    per_track: Tensor
    per_view: Tensor

    @property
    def median(self) -> float:
        ok = torch.isfinite(self.per_track)
        return float(self.per_track[ok].median()) if bool(ok.any()) else float("nan")


def held_out_error(tracks: Tracks, cameras: Cameras, views: list[int]) -> HeldOutError:
    """Triangulate every held-out track with ``cameras`` (observations in ``views`` only) and reproject.

    Returns:
        HeldOutError; tracks with fewer than two observations in ``views``, or behind a camera, are NaN.
    """
    n = len(cameras)
    include = torch.zeros(n, dtype=torch.bool)
    include[views] = True
    vis = tracks.visible & include[None]
    pix = tracks.pixels.double()
    proj = cameras.proj.double()
    X = triangulate_dlt(pix, vis, proj, dtype=torch.float64)
    finite = torch.isfinite(X).all(1) & (vis.sum(1) >= 2)
    err, z = reprojection_errors(torch.where(finite[:, None], X, torch.zeros_like(X)), pix, vis, proj)
    good = finite & ((z > 0) | ~vis).all(1)
    per_track = torch.where(good, err.sum(1) / vis.sum(1).clamp_min(1), torch.full_like(err[:, 0], float("nan")))
    per_view = torch.full((n,), float("nan"), dtype=torch.float64)
    for v in views:  # leave view v out of the triangulation, so that a misplaced view shows its whole error
        others = vis.clone()
        others[:, v] = False
        rows = vis[:, v] & (others.sum(1) >= 2)
        if not bool(rows.any()):
            continue
        Xv = triangulate_dlt(pix[rows], others[rows], proj, dtype=torch.float64)
        ok = torch.isfinite(Xv).all(1)
        if not bool(ok.any()):
            continue
        e, zv = reprojection_errors(Xv[ok], pix[rows][ok], vis[rows][ok], proj)
        front = ((zv > 0) | ~vis[rows][ok]).all(1)
        if bool(front.any()):
            per_view[v] = e[front, v].median()
    return HeldOutError(per_track, per_view)


@dataclass
class SparseEvidence:
    """Matches of view pairs from a matcher that shares nothing with the dense flows or the prior.

    Attributes:
        pairs: {(a, b): (pixels in view a (M, 2), pixels in view b (M, 2))}, a < b, float64.
    """

    pairs: dict[tuple[int, int], tuple[Tensor, Tensor]]


def sparse_evidence(images: Tensor, views: list[int], pairs: list[tuple[int, int]] | None = None,
                    matcher: str = "sift", device: str = "cpu") -> SparseEvidence:
    """Sparse matches under a fundamental-matrix check (MAGSAC++) of pairs of ``views``.

    Args:
        images: (N, H, W, 3) RGB in [0, 1].
        pairs: the pairs (a, b), a < b, to match (default: every pair of ``views``).
        matcher: "sift" (mutual ratio test) or a learned matcher of ``ggpt.matching.learned``.
    """
    from ggpt.matching.sparse import consistent_matches, extract_features

    if pairs is None:
        pairs = [(a, b) for i, a in enumerate(views) for b in views[i + 1:]]
    if matcher != "sift":
        from ggpt.matching.learned import verified_matches

        found = verified_matches(images, pairs, matcher, device)
        return SparseEvidence({k: (torch.from_numpy(pa).double(), torch.from_numpy(pb).double())
                               for k, (pa, pb) in found.items()})
    gray = images @ torch.tensor([0.299, 0.587, 0.114], dtype=images.dtype)  # as Views.gray
    used = sorted({v for pair in pairs for v in pair})
    feats = dict(zip(used, extract_features(gray[used]))) if used else {}
    out = {}
    for a, b in pairs:
        pa, pb = consistent_matches(feats[a], feats[b])
        if len(pa):
            out[(a, b)] = (torch.from_numpy(pa).double(), torch.from_numpy(pb).double())
    return SparseEvidence(out)


def symmetric_epipolar_distance(pa: Tensor, pb: Tensor, F: Tensor) -> Tensor:
    """(M,) mean distance (px) of each match to the other's epipolar line; x_bᵀ F x_a = 0.

    Args:
        pa, pb: (M, 2) pixels in views a and b; F: (3, 3) F[a, b] of ``fundamental_matrices``.
    """
    xa = torch.cat([pa, torch.ones_like(pa[:, :1])], 1).to(F.dtype)
    xb = torch.cat([pb, torch.ones_like(pb[:, :1])], 1).to(F.dtype)
    lb, la = xa @ F.T, xb @ F  # lines in view b of x_a, in view a of x_b
    r = (xb * lb).sum(1).abs()
    return 0.5 * (r / lb[:, :2].norm(dim=1) + r / la[:, :2].norm(dim=1))


def view_epipolar(evidence: SparseEvidence, cameras: Cameras, views: list[int]) -> dict[int, tuple[float, int]]:
    """Median symmetric epipolar distance (px) of each view's sparse matches to all others, and their count.

    Views without sparse matches are absent.
    """
    from ggpt.sfm.triangulation import fundamental_matrices

    F = fundamental_matrices(cameras)
    keep = set(views)
    per: dict[int, list[Tensor]] = {}
    for (a, b), (pa, pb) in evidence.pairs.items():
        if a in keep and b in keep:
            d = symmetric_epipolar_distance(pa, pb, F[a, b])
            per.setdefault(a, []).append(d)
            per.setdefault(b, []).append(d)
    return {v: (float(torch.cat(ds).median()), int(sum(len(d) for d in ds))) for v, ds in per.items()}


def confirm_move(evidence: SparseEvidence, prior: Cameras, adjusted: Cameras,
                 moved: list[tuple[int, int]], config: AcceptanceConfig = AcceptanceConfig(),
                 held: list[int] | tuple[int, ...] = ()) -> tuple[bool, str, dict[str, float]]:
    """Whether independent sparse matches say BA's large turns are right.

    A pair that turned may not see itself (its relative rotation follows from the views between),
    so the evidence is pooled per view: every view of a pair in ``moved`` needs
    ``confirm_min_matches`` sparse matches to all other views, whose median epipolar distance under
    BA's cameras is at most (1 - ``confirm_gain``) of the prior's or at most ``confirm_px``.
    A view in ``held`` kept its prior pose: its pairs turned because the other view moved, and
    that one's evidence decides.
    """
    views = sorted({v for pair in moved for v in pair} - set(held))
    every = sorted({v for pair in evidence.pairs for v in pair} | set(views))
    before, after = view_epipolar(evidence, prior, every), view_epipolar(evidence, adjusted, every)
    info: dict[str, float] = {}
    for v in views:
        count = before.get(v, (0.0, 0))[1]
        if count < config.confirm_min_matches:
            info["unconfirmed_view"] = float(v)
            return False, f"view {v}: {count} sparse matches to confirm it (need {config.confirm_min_matches})", info
        e0, e1 = before[v][0], after[v][0]
        info[f"sparse_epipolar_view{v}_px"] = e1
        if not (e1 <= (1.0 - config.confirm_gain) * e0 or e1 <= config.confirm_px):
            info["unconfirmed_view"] = float(v)
            return False, f"view {v}: sparse epipolar distance {e0:.3g} px -> {e1:.3g} px", info
    return True, f"{len(moved)} turned pair(s) confirmed by sparse matches", info


def sparse_veto(evidence: SparseEvidence, prior: Cameras, adjusted: Cameras, views: list[int],
                config: AcceptanceConfig = AcceptanceConfig()) -> tuple[list[int], dict[str, float]]:
    """Views that independent sparse matches say BA made worse.

    A view counts when it has ``confirm_min_matches`` sparse matches to the other ``views`` and
    their median epipolar distance under BA's cameras exceeds ``veto_ratio`` x the prior's +
    ``veto_slack_px``.

    Returns:
        the vetoed views and the numbers of the worst one (``sparse_worst_view``,
        ``sparse_worst_prior_px``, ``sparse_worst_ba_px``).
    """
    before, after = view_epipolar(evidence, prior, views), view_epipolar(evidence, adjusted, views)
    vetoed, worst, info = [], -float("inf"), {}
    for v in sorted(before):
        (e0, count), e1 = before[v], after[v][0]
        if count < config.confirm_min_matches:
            continue
        excess = e1 - (config.veto_ratio * e0 + config.veto_slack_px)
        if excess > worst:
            worst = excess
            info = {"sparse_worst_view": float(v), "sparse_worst_prior_px": e0, "sparse_worst_ba_px": e1}
        if excess > 0:
            vetoed.append(v)
    return vetoed, info


def cover_views(pairs: list[tuple[int, int]]) -> list[int]:
    """Few views that together touch every pair: greedily the view in most of the pairs left.

    One misplaced camera turns every relative rotation it takes part in; this names that camera
    rather than all of its partners.
    """
    left, out = list(pairs), []
    while left:
        counts: dict[int, int] = {}
        for a, b in left:
            counts[a] = counts.get(a, 0) + 1
            counts[b] = counts.get(b, 0) + 1
        v = max(sorted(counts), key=lambda x: counts[x])
        out.append(v)
        left = [p for p in left if v not in p]
    return sorted(out)


def accept_ba(tracks: Tracks, prior: Cameras, adjusted: Cameras, views: list[int],
              config: AcceptanceConfig = AcceptanceConfig(),
              evidence: Callable[[], SparseEvidence] | None = None,
              origin: Cameras | None = None, held: list[int] | tuple[int, ...] = ()
              ) -> tuple[bool, str, dict[str, float]]:
    """Compare the held-out error of the prior's and BA's cameras on the same tracks.

    Args:
        origin: the cameras the trust region is measured from (default ``prior``): a later
            grounding round starts from the last accepted cameras, but how far the result may be
            from the feed-forward prediction without sparse evidence is a bound on the whole way,
            not on each round's step (two steps of under 6 deg can end beyond it).
        held: views BA kept at their prior poses (``confirm_move``).
        evidence: independent sparse matches, computed only when BA turned a relative rotation
            beyond the trust region (without it, such a move is rejected) or passed the held-out
            test (then a view they say got worse rejects it, ``sparse_veto``).
    Returns:
        accepted, a one-line reason, and the numbers behind it (``heldout_prior_px``,
        ``heldout_ba_px``, ``heldout_tracks``, ``worst_view``, ``worst_view_prior_px``, ``worst_view_ba_px``,
        ``ba_move_confirmed``, and for a rejection ``ba_failed_check``: "trust_region", "focal",
        "too_few_heldout", "heldout_gain", "view_error" or "sparse_veto"); when particular views
        failed (a view's error grew, or the views of the pairs that turned too far), ``blamed_views``
        lists them.
    """
    if evidence is not None:  # computed at most once here, only when a test below needs it
        evidence = functools.cache(evidence)
    origin = prior if origin is None else origin
    rot, _ = relative_pose_errors(adjusted.extrinsics[views], origin.extrinsics[views])
    move = float(rot.max()) if len(rot) else 0.0
    focal = float((adjusted.intrinsics[views, 0, 0] / origin.intrinsics[views, 0, 0] - 1).abs().max())
    info: dict[str, float] = {"ba_rotation_change_deg": move, "ba_focal_change": focal}
    if move > config.max_rotation_change_deg:
        beyond = (f"BA turned a relative rotation by {move:.3g} deg (more than "
                  f"{config.max_rotation_change_deg:g} deg from the prior)")
        iu, ju = torch.triu_indices(len(views), len(views), offset=1)
        moved = [(views[int(a)], views[int(b)]) for a, b, r in zip(iu, ju, rot)
                 if float(r) > config.max_rotation_change_deg]
        if evidence is None or move > config.confirmed_rotation_change_deg:
            info.update(blamed_views=cover_views(moved), ba_failed_check="trust_region")
            return False, beyond, info
        ok, why, more = confirm_move(evidence(), origin, adjusted, moved, config, held)
        info.update(more, ba_move_confirmed=float(ok))
        if not ok:  # the view that could not be confirmed keeps its prior pose on a retry
            info["ba_failed_check"] = "trust_region"
            info["blamed_views"] = [int(more["unconfirmed_view"])] if "unconfirmed_view" in more else cover_views(moved)
            return False, f"{beyond}, not confirmed: {why}", info
    if focal > config.max_focal_change:
        info["ba_failed_check"] = "focal"
        return False, f"BA changed a focal length by {focal:.1%} (more than {config.max_focal_change:.0%})", info
    before, after = held_out_error(tracks, prior, views), held_out_error(tracks, adjusted, views)
    both = torch.isfinite(before.per_track) & torch.isfinite(after.per_track)
    info["heldout_tracks"] = float(both.sum())
    if int(both.sum()) < config.min_tracks:
        info["ba_failed_check"] = "too_few_heldout"
        return False, f"only {int(both.sum())} held-out tracks to judge BA by (need {config.min_tracks})", info
    e0, e1 = float(before.per_track[both].median()), float(after.per_track[both].median())
    info.update(heldout_prior_px=e0, heldout_ba_px=e1)
    if not e1 <= (1.0 - config.min_gain) * e0:
        info["ba_failed_check"] = "heldout_gain"
        return False, (f"held-out reprojection error {e0:.3g} px -> {e1:.3g} px: not {config.min_gain:.0%} "
                       "better than the prior's cameras"), info
    limit = config.view_ratio * before.per_view + config.view_slack_px
    worse = torch.nan_to_num(after.per_view - limit, nan=-1.0)
    v = int(worse.argmax())
    info.update(worst_view=float(v), worst_view_prior_px=float(before.per_view[v]),
                worst_view_ba_px=float(after.per_view[v]))
    if float(worse[v]) > 0:
        info["ba_failed_check"] = "view_error"
        info["blamed_views"] = torch.nonzero(worse > 0, as_tuple=True)[0].tolist()
        return False, (f"view {v}: held-out error {float(before.per_view[v]):.3g} px -> "
                       f"{float(after.per_view[v]):.3g} px"), info
    if config.veto_by_sparse and evidence is not None:
        vetoed, more = sparse_veto(evidence(), prior, adjusted, views, config)
        info.update(more)
        if vetoed:
            info["ba_failed_check"] = "sparse_veto"
            info["blamed_views"] = vetoed
            return False, (f"view {int(more['sparse_worst_view'])}: sparse epipolar distance "
                           f"{more['sparse_worst_prior_px']:.3g} px -> {more['sparse_worst_ba_px']:.3g} px "
                           "(SIFT matches BA never saw)"), info
    confirmed = f" ({move:.3g} deg turn confirmed by sparse matches)" if info.get("ba_move_confirmed") else ""
    return True, f"held-out reprojection error {e0:.3g} px -> {e1:.3g} px{confirmed}", info
