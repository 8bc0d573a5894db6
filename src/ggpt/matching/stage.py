"""The matching stage: dense warps, certainties and cycle errors for the selected ordered pairs of views."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace

import numpy as np
import torch
from torch import Tensor

from ggpt.matching.base import build_matcher, expand_matchers
from ggpt.matching.cycle import pair_cycle_error, transitive_support
from ggpt.matching.default import FlowMatcherConfig, farneback_config, ncc_shift
from ggpt.matching.photometric import to_gray
from ggpt.matching.pairs import select_pairs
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
    sigmas and the matchers' ``certainty_power`` were chosen on the ``dev`` split
    (docs/decisions.md#cycle-sigmas).
    """

    matcher: str = "default"
    second: str | None = None
    min_overlap: float = 0.05  # pairs where fewer of view i's prior points land in view k are skipped
    pairs: str = "auto"  # "auto": each view to its ``partners`` best views by prior co-visibility; "all"
    # k of "auto" (N <= max(k + 1, all_pairs_up_to) matches every pair): 6 holds the object rings that 5 loses
    # (docs/decisions.md#pair-partners)
    partners: int = 6
    all_pairs_up_to: int = 8
    pair_rank: str = "overlap"  # partners by "overlap" or by triangulable "coverage" (ggpt.matching.pairs)
    # the "union" of every view's k choices, or degree-"bounded" pairs: bounded lost on the evaluation splits what
    # it saved in time (docs/decisions.md#pair-degree)
    pair_degree: str = "union"
    cover_depth: int = 2
    workers: int = 0  # pairs matched at once on threads; 0: torch's thread count (set by the command)
    device: str = "cpu"  # for learned matchers
    cycle_sigma_px: float = 0.9
    cycle_sigma_alone_px: float = 0.15
    cycle_sigma_pair_px: float = 0.4  # two views only
    support_px: float = 1.5
    support_views: int = 6  # third views tried per pair (the most overlapping ones)
    sparse_init: bool = False  # correct the prior's starting warps by sparse matches (ggpt.matching.sparse)
    sparse_matcher: str = "sift"  # which sparse matches: "sift" or a learned one (ggpt.matching.learned)
    sparse: SparseConfig = field(default_factory=SparseConfig)
    dis: FlowMatcherConfig = field(default_factory=FlowMatcherConfig)
    farneback: FlowMatcherConfig = field(default_factory=farneback_config)
    roma_width: int = 1920  # RoMa upsampling width (supplementary C.1: full-HD inputs)
    ufm_model: str = "infinity1096/UFM-Refine"  # supplementary C.1

    def with_shift_search(self, mode: str) -> "MatchConfig":
        """The same options with both classical flows' global shift found by ``mode`` ("phase" or "ncc")."""
        return replace(self, dis=replace(self.dis, shift_search=mode), farneback=replace(self.farneback, shift_search=mode))


def match_views(views: Views, prior: Prior | None, config: MatchConfig | None = None) -> Matches:
    """Dense matches between the selected ordered pairs of views (``ggpt.matching.pairs``).

    Args:
        views: N images (N, H, W, 3) at working resolution.
        prior: the feed-forward prior at the same H, W; its projected points seed the default
            matcher and decide which pairs overlap and are matched. ``None`` matches every pair
            from scratch.
        config: which matcher(s), which pairs and options.
    Returns:
        Matches of P ordered pairs (both directions of each chosen pair) with warp (P, H, W, 2),
        certainty (P, H, W) and cycle error (P, H, W); where a classical matcher won, the
        certainty includes the cycle and third-view evidence (see ``MatchConfig``).

    Memory: the result (16 bytes per pixel and pair) plus, while a pair is matched, a few (H, W)
    maps per matcher and direction; the third-view check adds 1 byte per pixel and pair and
    (``support_views`` x 3) float maps.
    """
    config = config or MatchConfig()
    if prior is not None and tuple(prior.points.shape[:3]) != (len(views), views.height, views.width):
        raise ValidationError(f"match_views: prior point maps {tuple(prior.points.shape[:3])} do not match "
                              f"views {(len(views), views.height, views.width)}")
    names = [m for name in (config.matcher, config.second) if name for m in expand_matchers(name)]
    selection = select_pairs(prior, len(views), config.pairs, config.partners, config.min_overlap,
                             config.all_pairs_up_to, config.pair_rank, cover_depth=config.cover_depth,
                             degree=config.pair_degree)
    result, weighted = _match_pairs(views, prior, selection.pairs, names, config)
    result.selection = selection
    if weighted is not False:
        _consistency_weighting(result, weighted, config)
    return result


def _consistency_weighting(m: Matches, weighted, config: MatchConfig) -> None:
    """C <- C * exp(-E^2 / 2 sigma^2) where ``weighted``, in place; sigma by third-view support (``MatchConfig``).

    ``weighted`` is True (everywhere) or a (P, H, W) bool.
    """
    if len(m) < 3:
        support = None
    else:
        support = transitive_support(m, config.support_px, config.support_views)
    certainty = m.certainty  # the stage owns these maps
    for p in range(len(m.pairs)):
        if support is None:
            sigma = torch.full_like(m.cycle_error[p], config.cycle_sigma_pair_px)
        else:
            sigma = torch.where(support[p], config.cycle_sigma_px, config.cycle_sigma_alone_px)
        factor = torch.exp(-0.5 * (m.cycle_error[p] / sigma) ** 2)
        certainty[p] = certainty[p] * factor if weighted is True else torch.where(
            weighted[p], certainty[p] * factor, certainty[p])


def _match_pairs(views: Views, prior: Prior | None, pairs: Tensor, names: list[str], config: MatchConfig):
    """Each matcher over the ordered ``pairs`` (both directions of each), ensembled per pair.

    Both directions of a pair are matched together, so its cycle errors and the ensemble (the
    smaller cycle error wins, per pixel) are done before the next pair: one set of (P, H, W)
    arrays is held, whatever the number of matchers.

    Returns:
        Matches, and where the stage weights the certainty: False (nowhere), True (everywhere) or
        a (P, H, W) bool (an ensemble of classical and learned matchers).
    """
    ncc = shared_ncc_shift(config, names) if prior is not None else None
    if ncc is not None:  # searched once per pair by the starts below, not once by every flow
        config = replace(config, dis=replace(config.dis, global_shift=False),
                         farneback=replace(config.farneback, global_shift=False))
    matchers = [build_matcher(name, config) for name in names]
    flags = [bool(getattr(m, "consistency_weighting", False)) for m in matchers]
    mixed = len(set(flags)) > 1
    n, h, w = len(views), views.height, views.width
    index = torch.full((n, n), -1, dtype=torch.long)
    index[pairs[:, 0], pairs[:, 1]] = torch.arange(len(pairs))
    if bool((index[pairs[:, 1], pairs[:, 0]] < 0).any()):
        raise ValidationError("match_views: every selected pair (i, k) needs (k, i) as well, for its cycle error")
    p_all = len(pairs)
    warp = torch.full((p_all, h, w, 2), UNMATCHED)
    certainty = torch.zeros(p_all, h, w)
    cyc = torch.full((p_all, h, w), float("inf"))
    weighted = torch.zeros(p_all, h, w, dtype=torch.bool) if mixed else flags[0]
    starts = InitialWarps(views, prior, config, ncc) if prior is not None else None

    def match_pair(a: int, b: int, members: list) -> list:
        """Both directions of (a, b) by every matcher, with their cycle errors (no shared state)."""
        init_ab = starts.warp(a, b) if starts is not None else None
        init_ba = starts.warp(b, a) if starts is not None else None
        out = []
        for name, matcher in zip(names, members):
            fw = _run(matcher, name, views, a, b, init_ab, (h, w))
            bw = _run(matcher, name, views, b, a, init_ba, (h, w))
            out.append((fw, bw, pair_cycle_error(fw.warp, bw.warp), pair_cycle_error(bw.warp, fw.warp)))
        return out

    def store(a: int, b: int, results: list) -> None:
        pab, pba = int(index[a, b]), int(index[b, a])
        for j, (fw, bw, e_ab, e_ba) in enumerate(results):
            for p, r, e in ((pab, fw, e_ab), (pba, bw, e_ba)):
                if not j:  # the first matcher fills the pair
                    warp[p], certainty[p], cyc[p] = r.warp, r.certainty, e
                    if mixed:
                        weighted[p] = flags[j]
                    continue
                take = e < cyc[p]
                warp[p] = torch.where(take[..., None], r.warp, warp[p])
                certainty[p] = torch.where(take, r.certainty, certainty[p])
                cyc[p] = torch.where(take, e, cyc[p])
                if mixed:
                    weighted[p] = torch.where(take, flags[j], weighted[p])

    jobs = [(a, b) for a, b in pairs.tolist() if a < b]
    workers = min(config.workers or torch.get_num_threads(), len(jobs))
    if starts is not None and starts.features is not None:
        workers = 1  # the sparse correction caches per pair: kept on one thread
    if workers <= 1:
        for a, b in jobs:
            store(a, b, match_pair(a, b, matchers))
    else:
        _match_threaded(jobs, workers, lambda: [build_matcher(name, config) for name in names], match_pair, store)
    if starts is not None and starts.features is not None:
        log.info("matching: %s", starts.summary())
    return Matches(pairs, warp, certainty, cyc, n), weighted


def _match_threaded(jobs: list[tuple[int, int]], workers: int, make_matchers, match_pair, store) -> None:
    """Pairs on ``workers`` threads, each with matchers of its own; results stored in job order.

    OpenCV and torch release the GIL in the flows, remaps and lookups, so the threads run on the
    cores at once; OpenCV's and torch's own threads are set to one meanwhile (workers x threads
    never exceeds the cores), and at most 2 x ``workers`` pairs are in flight, so memory stays at a
    few pairs beyond the result. The result does not depend on ``workers``.
    """
    import threading
    from collections import deque
    from concurrent.futures import ThreadPoolExecutor

    import cv2

    local = threading.local()

    def run(ab):
        if not hasattr(local, "matchers"):
            local.matchers = make_matchers()
        return ab, match_pair(*ab, local.matchers)

    cv_threads, torch_threads = cv2.getNumThreads(), torch.get_num_threads()
    cv2.setNumThreads(1)
    torch.set_num_threads(1)
    try:
        with ThreadPoolExecutor(workers) as pool:
            pending: deque = deque()
            todo = iter(jobs)
            for ab in todo:
                pending.append(pool.submit(run, ab))
                if len(pending) >= 2 * workers:
                    store(*_unpack(pending.popleft().result()))
            while pending:
                store(*_unpack(pending.popleft().result()))
    finally:
        cv2.setNumThreads(cv_threads)
        torch.set_num_threads(torch_threads)


def _unpack(item):
    (a, b), results = item
    return a, b, results


def _run(matcher, name: str, views: Views, i: int, k: int, init, shape: tuple[int, int]):
    """One matcher on the ordered pair i -> k, checked, as float32 on the CPU with certainty in [0, 1]."""
    pair = matcher.match(views.images[i], views.images[k], init)
    if tuple(pair.warp.shape) != (*shape, 2):
        raise ValidationError(f"matcher {name!r} returned a warp of shape {tuple(pair.warp.shape)} "
                              f"for views {i} -> {k}; expected {(*shape, 2)}")
    return type(pair)(pair.warp.float().cpu(), pair.certainty.float().cpu().clamp(0.0, 1.0))


def shared_ncc_shift(config: MatchConfig, names: list[str]) -> tuple[int, float] | None:
    """(range px, minimum gain) of the NCC shift search when every matcher in ``names`` is a classical
    flow that starts with the same one (``FlowMatcherConfig.shift_search = "ncc"``), else None.

    That shift depends only on the two images and the starting warp, so ``match_views`` then
    searches it once per ordered pair (``InitialWarps``) instead of once per flow.
    """
    flows = {"dis": config.dis, "farneback": config.farneback}
    if not names or any(name not in flows for name in names):
        return None
    searches = {(c.global_shift, c.shift_search, c.shift_range_px, c.shift_min_gain) for c in (flows[n] for n in names)}
    if len(searches) != 1:
        return None
    on, mode, max_shift, min_gain = searches.pop()
    return (max_shift, min_gain) if on and mode == "ncc" else None


class InitialWarps:
    """The starting warp of every pair: the prior's, corrected by sparse matches (``ggpt.matching.sparse``)
    and shifted by the NCC search (``ncc_shift``) when ``ncc`` = (range px, minimum gain) is given.

    Sparse matches are computed once per unordered pair; ``corrections`` records per ordered pair
    how its start was made.
    """

    def __init__(self, views: Views, prior: Prior, config: MatchConfig,
                 ncc: tuple[int, float] | None = None) -> None:
        self.views, self.prior, self.config, self.ncc = views, prior, config, ncc
        learned = config.sparse_init and config.sparse_matcher != "sift"
        self.features = extract_features(views.gray(), config.sparse) if config.sparse_init and not learned else None
        self.learned = config.sparse_matcher if learned else None
        self._pairs: dict[tuple[int, int], tuple] = {}
        self.corrections: dict[tuple[int, int], PairCorrection] = {}

    def warp(self, i: int, k: int) -> Tensor:
        """The starting warp i -> k (H, W, 2): ``prior_warps``, corrected by sparse matches and shifted
        by the NCC search when enabled (the shift on the same gray images a flow would search it on)."""
        init, _ = prior_warps(self.prior, i, [k])
        start = init[0]
        if self.features is not None or self.learned:
            cams = self.prior.cameras
            pa, pb = self._matches(i, k)
            c = correct_warp(self.prior.points[i], cams.extrinsics[k], cams.intrinsics[k], start, pa, pb,
                             self.config.sparse)
            self.corrections[(i, k)] = c
            start = c.warp
        if self.ncc is None:
            return start
        warp = np.nan_to_num(start.detach().cpu().numpy().astype(np.float32), nan=-1.0, posinf=-1.0, neginf=-1.0)
        gray_i, gray_k = (to_gray(self.views.images[v].detach().cpu().numpy().astype(np.float32)) for v in (i, k))
        return torch.from_numpy(warp + ncc_shift(gray_i, gray_k, warp, *self.ncc)[0])

    def _matches(self, i: int, k: int):
        key = (min(i, k), max(i, k))
        if key not in self._pairs and self.learned:
            from ggpt.matching.learned import verified_matches

            found = verified_matches(self.views.images, [key], self.learned, self.config.device,
                                     self.config.sparse.ransac_px)
            empty = np.zeros((0, 2), np.float32)
            self._pairs[key] = found.get(key, (empty, empty))
        elif key not in self._pairs:
            self._pairs[key] = consistent_matches(self.features[key[0]], self.features[key[1]], self.config.sparse)
        pa, pb = self._pairs[key]
        return (pa, pb) if i == key[0] else (pb, pa)

    def summary(self) -> str:
        c = list(self.corrections.values())
        fixed = [x for x in c if x.method != "prior"]
        shift = float(np.median([x.median_shift_px for x in fixed])) if fixed else 0.0
        return (f"{len(fixed)} of {len(c)} pair starts corrected by sparse matches "
                f"(median shift {shift:.1f} px, median {np.median([x.matches for x in c]) if c else 0:.0f} matches)")
