"""Which pairs of views to match: every view to its k best partners by the prior's co-visibility.

Matching every ordered pair costs N (N - 1) dense flows; along a walk-through most of those pairs
see nothing in common. The prior already says which views overlap: project view i's points into
view k and count how many land inside its image, in front of it, at a depth that agrees with
view k's own prior depth there (not hidden behind a wall). By default (``degree="union"``) each
view keeps its ``partners`` best and the union of those choices is matched; since the choices
are rarely mutual a view ends with more than ``partners``. With ``degree="bounded"`` the pairs go
in best first while both of their views have fewer than ``partners``, and views left short take
their best remaining candidates, so most views end with exactly ``partners`` (at 16 views and
k = 6, 98-108 ordered pairs against 108-134 for the union). Both directions of every chosen pair
are matched, since the cycle check of i -> k needs k -> i. If the graph falls apart into pieces,
the best pair between two pieces is added until it is connected or no overlapping pair is left
(views that overlap nothing are reported by the SfM stage, as before).

Which partners: a match only becomes X_s where its rays meet at 3 degrees or more (the DLT
filter), so the nearest views (short baselines: along an outdoor walk far facades meet at well
under a degree) overlap most but triangulate least. ``rank="coverage"`` picks a view's partners
greedily: each next partner is the candidate that makes the most of the view's sampled pixels
*triangulable* (seen and depth-consistent in the partner, rays at least ``min_angle_deg`` apart)
by a first or second partner (``cover_depth``); once no candidate adds any, the rest go by
overlap. ``rank="overlap"`` (the default) takes the most-overlapping views: wider partners
triangulate more of what they match but match less (docs/decisions.md#pair-ranking). Part of what
the wide baselines give comes back without matching them: the DLT tracks chain one hop further
(``ggpt.sfm.pipeline._chain_beyond``).

Cost: the score projects a pixel subsample (``stride``) of every view into every camera, about
N^2 H W / stride^2 projections; when it selects pairs ``stride`` grows with N so that this stays
near ``SCORE_BUDGET`` (about a second on one core). When every pair is kept anyway (few views)
all pixels are projected, so that the ``min_overlap`` rule is exactly the one matching used before.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import torch
from torch import Tensor

from ggpt.geometry.camera import project, world_to_camera
from ggpt.types import Prior

log = logging.getLogger(__name__)

SCORE_BUDGET = 16_000_000  # point projections the co-visibility score may cost when it selects pairs


@dataclass
class PairSelection:
    """The chosen ordered pairs and why.

    Attributes:
        pairs: (P, 2) long (i, k), both directions of every chosen pair, sorted.
        visible: (N, N) share of view i's pixels whose prior point lands in view k's image in front
            of it (the ``min_overlap`` rule; NaN without a prior).
        score: (N, N) symmetric co-visibility min(c[i, k], c[k, i]), c the share that also agrees
            with view k's prior depth (NaN without a prior).
        all_pairs: whether every candidate pair was kept (no selection happened).
        bridges: unordered pairs added to connect the graph.
        isolated: views with no pair at all.
    """

    pairs: Tensor
    visible: Tensor
    score: Tensor
    all_pairs: bool
    bridges: list[tuple[int, int]] = field(default_factory=list)
    isolated: list[int] = field(default_factory=list)

    def summary(self) -> dict:
        n = self.visible.shape[0]
        return {"matched_pairs": len(self.pairs), "all_ordered_pairs": n * (n - 1), "all_pairs": self.all_pairs,
                "bridges": [list(b) for b in self.bridges], "isolated_views": self.isolated}


def score_stride(n: int, h: int, w: int, budget: int = SCORE_BUDGET) -> int:
    """Pixel stride of the co-visibility score: 1 while N^2 H W projections fit ``budget``."""
    return max(1, math.ceil(math.sqrt(n * n * h * w / budget)))


def covisibility(prior: Prior, stride: int = 1, depth_tol: float = 0.15) -> tuple[Tensor, Tensor]:
    """Co-visibility of every ordered pair of views under the prior.

    Args:
        prior: points (N, H, W, 3) and cameras.
        stride: every ``stride``-th pixel of each view (rows and columns) is projected.
        depth_tol: a projected point agrees with view k when its depth is within this fraction
            of view k's prior depth at the nearest pixel.
    Returns:
        visible (N, N): share of view i's sampled pixels inside view k's image and in front of it;
        agree (N, N): the share that also agrees with view k's depth. Both 0 on the diagonal.
    """
    visible, agree, _ = _covisibility(prior, stride, depth_tol, None)
    return visible, agree


def triangulable(prior: Prior, stride: int = 1, depth_tol: float = 0.15,
                 min_angle_deg: float = 3.0) -> tuple[Tensor, Tensor, list[Tensor]]:
    """``covisibility`` plus, per view i, which sampled pixels each other view could triangulate.

    Returns:
        visible, agree (N, N) as ``covisibility``; wide: N masks (N, M) bool, M the sampled pixels
        of view i: the point agrees with view k (as counted in ``agree``) and the rays from the
        two camera centres meet at it at ``min_angle_deg`` or more (False on k = i).
    """
    return _covisibility(prior, stride, depth_tol, min_angle_deg)


def _covisibility(prior: Prior, stride: int, depth_tol: float, min_angle_deg: float | None):
    n, h, w, _ = prior.points.shape
    ext, K = prior.cameras.extrinsics, prior.cameras.intrinsics
    depth = world_to_camera(prior.points.reshape(n, -1, 3), ext)[..., 2].reshape(n, h, w)
    centres = prior.cameras.centers
    visible, agree, wide = torch.zeros(n, n), torch.zeros(n, n), []
    cos_max = math.cos(math.radians(min_angle_deg)) if min_angle_deg is not None else 0.0
    for i in range(n):
        pts = prior.points[i, ::stride, ::stride].reshape(1, -1, 3)
        pix, z = project(pts.expand(n, -1, -1), ext, K)  # (N, M, 2), (N, M)
        x, y = pix[..., 0], pix[..., 1]
        inside = (z > 0) & (x >= -0.5) & (x <= w - 0.5) & (y >= -0.5) & (y <= h - 0.5)
        u = x.round().long().clamp(0, w - 1)
        v = y.round().long().clamp(0, h - 1)
        d = depth[torch.arange(n)[:, None], v, u]  # (N, M) view k's own depth where the point lands
        ok = inside & ((z - d).abs() <= depth_tol * d.abs())
        ok[i] = False
        visible[i] = inside.float().mean(1)
        agree[i] = ok.float().mean(1)
        if min_angle_deg is not None:
            rays = torch.nn.functional.normalize(pts[0][None] - centres[:, None], dim=-1)  # (N, M, 3)
            cos = (rays * rays[i][None]).sum(-1)
            wide.append(ok & (cos <= cos_max))
    visible.fill_diagonal_(0.0)
    agree.fill_diagonal_(0.0)
    return visible, agree, wide


def all_ordered_pairs(n: int) -> Tensor:
    i, k = torch.nonzero(~torch.eye(n, dtype=torch.bool), as_tuple=True)
    return torch.stack([i, k], 1)


def select_pairs(prior: Prior | None, num_views: int, mode: str = "auto", partners: int = 6,
                 min_overlap: float = 0.05, all_up_to: int = 8, rank: str = "overlap",
                 min_angle_deg: float = 3.0, cover_depth: int = 2, degree: str = "union") -> PairSelection:
    """The ordered pairs ``match_views`` matches.

    Candidates are the pairs where each view's prior points land in the other's image for at
    least ``min_overlap`` of its pixels (both directions; a one-way overlap fails the cycle check
    anyway). ``mode`` "all", N <= ``partners`` + 1 or N <= ``all_up_to`` keeps every candidate
    (at 8 views selection would save a few of 56 pairs, and the 4- and 8-view splits keep the
    numbers they were measured with); "auto" keeps each view's ``partners`` best candidates by
    ``covisibility`` agreement (``rank="overlap"``) or by triangulable coverage (``rank="coverage"``,
    the module docstring) and connects the graph. ``degree`` says how the views' choices combine:
    "union" matches every pair some view chose (a view ends with ``partners`` or more, about
    1.2 k N ordered pairs at 16 views); "bounded" (``bounded_partners``, overlap ranking only) takes
    the best pairs while both of their views have fewer than ``partners``, then tops up the views
    left short, so most views end with exactly ``partners`` (about k N ordered pairs). Without a
    prior every ordered pair is matched.
    """
    if mode not in ("auto", "all"):
        raise ValueError(f"pair selection: expected 'auto' or 'all', got {mode!r}")
    if rank not in ("coverage", "overlap"):
        raise ValueError(f"pair selection: rank expected 'overlap' or 'coverage', got {rank!r}")
    if degree not in ("union", "bounded"):
        raise ValueError(f"pair selection: degree expected 'union' or 'bounded', got {degree!r}")
    if degree == "bounded" and rank != "overlap":
        raise ValueError("pair selection: degree 'bounded' ranks pairs by overlap; rank 'coverage' needs degree "
                         "'union' (MatchConfig.pair_degree, --pair-degree union)")
    n = num_views
    if prior is None:
        nan = torch.full((n, n), float("nan"))
        return PairSelection(all_ordered_pairs(n), nan, nan.clone(), True)
    _, h, w, _ = prior.points.shape
    everything = mode == "all" or n <= max(partners + 1, all_up_to)
    # every pixel where the min_overlap rule alone decides (the numbers of all pairs stay exact)
    coverage = rank == "coverage" and not everything
    if coverage:
        visible, agree, wide = triangulable(prior, score_stride(n, h, w), min_angle_deg=min_angle_deg)
    else:
        visible, agree = covisibility(prior, 1 if everything else score_stride(n, h, w))
    cand = (visible >= min_overlap) & (visible.T >= min_overlap)
    cand.fill_diagonal_(False)
    score = torch.minimum(agree, agree.T)
    if everything:
        chosen = cand.clone()
        bridges: list[tuple[int, int]] = []
    else:
        ranked = torch.where(cand, score, torch.full_like(score, -1.0))
        chosen = torch.zeros(n, n, dtype=torch.bool)
        if degree == "bounded":
            chosen = bounded_partners(ranked, partners)
        elif coverage:
            for i in range(n):
                chosen[i, greedy_partners(wide[i], ranked[i], partners, cover_depth)] = True
        else:
            top = ranked.topk(min(partners, n - 1), dim=1)
            for i in range(n):
                keep = top.indices[i][top.values[i] > 0]
                chosen[i, keep] = True
        chosen = chosen | chosen.T
        bridges = _connect(chosen, cand, score)
    isolated = [i for i in range(n) if not bool(chosen[i].any())]
    i, k = torch.nonzero(chosen, as_tuple=True)
    sel = PairSelection(torch.stack([i, k], 1), visible, score, everything, bridges, isolated)
    log.info("pair selection: %d of %d ordered pairs (%s)%s", len(sel.pairs), n * (n - 1),
             "all candidates" if everything else f"{partners} partners a view",
             f", {len(bridges)} bridging pair(s) added" if bridges else "")
    return sel


def bounded_partners(ranked: Tensor, partners: int) -> Tensor:
    """A pair graph in which views have ``partners`` pairs each, as far as the candidates allow.

    Pairs go in by score, best first, while both of their views have fewer than ``partners``;
    then each view still short (its best candidates went to views that were full) takes its best
    remaining candidates, which may push those views above ``partners``.

    Args:
        ranked: (N, N) symmetric pair scores, <= 0 where a pair is no candidate.
        partners: the degree each view aims at.
    Returns:
        (N, N) symmetric bool, the chosen pairs.
    """
    n = ranked.shape[0]
    iu = torch.triu_indices(n, n, 1)
    vals = ranked[iu[0], iu[1]]
    degree = [0] * n
    chosen = torch.zeros(n, n, dtype=torch.bool)

    def take(a: int, b: int) -> None:
        chosen[a, b] = chosen[b, a] = True
        degree[a] += 1
        degree[b] += 1

    for o in torch.argsort(vals, descending=True, stable=True).tolist():
        if float(vals[o]) <= 0:
            break
        a, b = int(iu[0, o]), int(iu[1, o])
        if degree[a] < partners and degree[b] < partners:
            take(a, b)
    for a in range(n):
        row = torch.where(chosen[a], torch.full_like(ranked[a], -1.0), ranked[a])
        row[a] = -1.0
        for b in torch.argsort(row, descending=True, stable=True).tolist():
            if degree[a] >= partners or float(row[b]) <= 0:
                break
            take(a, b)
    return chosen


def greedy_partners(wide: Tensor, overlap: Tensor, partners: int, depth: int = 2) -> list[int]:
    """One view's partners: greedy coverage of its triangulable pixels, then the most overlapping.

    Args:
        wide: (N, M) bool, which of the view's M sampled pixels each view could triangulate.
        overlap: (N,) ranking score of each view, <= 0 for views that are not candidates.
        partners: how many to pick (fewer when fewer views score > 0).
        depth: a pixel stops counting once this many chosen partners can triangulate it.
    Returns:
        the chosen views in the order they were picked.
    """
    count = torch.zeros(wide.shape[1], dtype=torch.long)
    free = overlap > 0
    picked: list[int] = []
    while len(picked) < partners and bool(free.any()):
        gain = (wide & (count < depth)[None]).sum(1)  # (N,) pixels a view would newly cover
        gain = torch.where(free, gain, torch.full_like(gain, -1))
        best = int(gain.max())
        if best > 0:  # the most new coverage; of those, the most overlapping
            tied = gain == best
            k = int(torch.where(tied, overlap, torch.full_like(overlap, -2.0)).argmax())
        else:
            k = int(torch.where(free, overlap, torch.full_like(overlap, -2.0)).argmax())
        picked.append(k)
        free[k] = False
        count += wide[k].long()
    return picked


def components(adjacency: Tensor) -> list[int]:
    """Connected-component label of every node of a symmetric (N, N) bool graph (breadth first)."""
    n = adjacency.shape[0]
    label = [-1] * n
    for s in range(n):
        if label[s] >= 0:
            continue
        label[s], queue = s, [s]
        while queue:
            a = queue.pop()
            for b in torch.nonzero(adjacency[a], as_tuple=True)[0].tolist():
                if label[b] < 0:
                    label[b] = s
                    queue.append(b)
    return label


def _connect(chosen: Tensor, cand: Tensor, score: Tensor) -> list[tuple[int, int]]:
    """Add the best-scoring candidate pair between two components until one is left (in place)."""
    added = []
    while True:
        label = torch.tensor(components(chosen))
        across = cand & (label[:, None] != label[None, :])
        # views without any pair are isolated, not a piece to bridge to, unless a candidate exists
        if not bool(across.any()):
            return added
        s = torch.where(across, score, torch.full_like(score, -1.0))
        a, b = divmod(int(s.argmax()), s.shape[1])
        chosen[a, b] = chosen[b, a] = True
        added.append((min(a, b), max(a, b)))
