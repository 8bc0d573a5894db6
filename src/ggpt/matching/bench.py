"""``ggpt bench matching``: precision and coverage of the dense matches against exact ground truth.

Metrics (over all ordered pairs i != k of a scene):

- ``match_precision_2px``: of the M_DLT matches (C > ε_DLT and cycle error < ε) at pixels with GT
  depth, the share (%) whose warp lies within 2 px of the GT correspondence. A match at a pixel that
  is not co-visible in view k (occluded, or projecting outside it) counts as wrong.
- ``match_coverage``: of the co-visible pixels (GT depth, in front of k, inside k, not occluded),
  the share (%) that carry an M_DLT match.
- ``time_matching_s``: wall time of ``match_views``; ``cpu_matching_s`` its process CPU time
  (the two differ on a shared machine).
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import Tensor

from ggpt.io.scene import list_scene_dirs
from ggpt.types import GroundTruth, Matches

log = logging.getLogger(__name__)


@dataclass
class MatchThresholds:
    cycle_px: float = 4.0  # ε
    conf_dlt: float = 0.1  # ε_DLT
    correct_px: float = 2.0
    occlusion_rel: float = 0.02  # relative depth agreement for co-visibility


def gt_warp(gt: GroundTruth, occlusion_rel: float = 0.02) -> tuple[Tensor, Tensor]:
    """Ground-truth correspondences of all ordered pairs (``ggpt.synth.correspondence`` per pair).

    Args:
        gt: depths (N, H, W) and metric cameras.
        occlusion_rel: relative depth tolerance of the occlusion test.
    Returns:
        warp (N, N, H, W, 2) in pixels of view k (NaN without GT depth), and covisible
        (N, N, H, W) bool (False on the diagonal).
    """
    from ggpt.synth.correspondence import gt_correspondences

    n, h, w = gt.depths.shape
    warp = torch.full((n, n, h, w, 2), float("nan"))
    covisible = torch.zeros(n, n, h, w, dtype=torch.bool)
    for i in range(n):
        for k in range(n):
            if i != k:
                warp[i, k], covisible[i, k] = gt_correspondences(
                    gt.depths[i], gt.depths[k], gt.cameras.subset([i]), gt.cameras.subset([k]), rel_tol=occlusion_rel)
    return warp, covisible


def match_scores(matches: Matches, gt: GroundTruth, thresholds: MatchThresholds | None = None) -> dict[str, float]:
    """``match_precision_2px`` and ``match_coverage`` (both in %) of ``matches`` against ``gt``.

    Coverage counts the co-visible pixels of every ordered pair, matched or not (a pair that pair
    selection left out covers nothing); precision counts the trusted matches of the matched pairs.
    """
    from ggpt.synth.correspondence import gt_correspondences

    t = thresholds or MatchThresholds()
    n = len(matches)
    scored_n = correct_n = covered_n = covisible_n = 0
    errors = []
    for i in range(n):
        for k in range(n):
            if i == k:
                continue
            warp_gt, covisible = gt_correspondences(gt.depths[i], gt.depths[k], gt.cameras.subset([i]),
                                                    gt.cameras.subset([k]), rel_tol=t.occlusion_rel)
            covisible_n += int(covisible.sum())
            p = matches.pair(i, k)
            if p < 0:
                continue
            m_dlt = (matches.certainty[p] > t.conf_dlt) & (matches.cycle_error[p] < t.cycle_px)
            err = (matches.warp[p] - warp_gt).norm(dim=-1)
            scored = m_dlt & gt.valid[i]
            scored_n += int(scored.sum())
            correct_n += int((scored & covisible & (err < t.correct_px)).sum())
            covered_n += int((m_dlt & covisible).sum())
            errors.append(err[scored & covisible])
    errors = torch.cat(errors) if errors else torch.zeros(0)
    return {
        "match_precision_2px": 100.0 * correct_n / max(scored_n, 1),
        "match_coverage": 100.0 * covered_n / max(covisible_n, 1),
        "median_error_px": float(errors.median()) if len(errors) else float("nan"),
        "matches": int(sum(int(((matches.certainty[p] > t.conf_dlt) & (matches.cycle_error[p] < t.cycle_px)).sum())
                           for p in range(len(matches.pairs)))),
    }


def bench_scene(scene, config=None, thresholds: MatchThresholds | None = None) -> dict[str, float]:
    """Match one scene (``ggpt.types.Scene`` with ground truth) and score it."""
    from ggpt.matching.stage import MatchConfig, match_views

    if scene.gt is None:
        raise FileNotFoundError(f"scene {scene.root}: no ground truth (extrinsics.npy, intrinsics.npy, depths/)")
    start, cpu = time.perf_counter(), time.process_time()
    matches = match_views(scene.views, scene.prior, config or MatchConfig())
    elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu
    scores = match_scores(matches, scene.gt, thresholds)
    return {"views": len(scene.views), **scores, "time_matching_s": elapsed, "cpu_matching_s": cpu}


def sparse_scores(scene, name: str, thresholds: MatchThresholds | None = None, ransac_px: float = 1.5) -> dict:
    """One learned (or SIFT) sparse matcher on every unordered pair of a scene, against ground truth.

    ``correct_per_pair``: verified matches within ``correct_px`` of the GT correspondence (a match at a
    pixel not co-visible counts as wrong), averaged over the pairs; ``precision_2px``: their share of the
    verified matches at pixels with GT depth; ``coverage``: share of the 16 x 16 px cells of co-visible
    area (both directions) that hold a correct match; ``obs_per_track``: views per joined track
    (``ggpt.sfm.learned_tracks``); times per image (extraction) and per pair (matching + verification).
    """
    from ggpt.matching.learned import SparseMatcher, SparseMatcherConfig, fundamental_inliers
    from ggpt.sfm.learned_tracks import join_tracks
    from ggpt.synth.correspondence import gt_correspondences

    t = thresholds or MatchThresholds()
    gt, images = scene.gt, scene.views.images
    n, h, w = gt.depths.shape
    m = SparseMatcher(SparseMatcherConfig(name=name))
    t0 = time.perf_counter()
    feats = [m.extract(images[i]) for i in range(n)]
    t_extract = (time.perf_counter() - t0) / n
    found, correct, scored, covered, cells, t_pair = {}, [], 0, 0, 0, 0.0
    cell = 16
    for i in range(n):
        for k in range(i + 1, n):
            t1 = time.perf_counter()
            idx, _ = m.match(feats[i], feats[k], (w, h), (w, h))
            pa, pb = fundamental_inliers(feats[i].keypoints[idx[:, 0]].numpy(), feats[k].keypoints[idx[:, 1]].numpy(),
                                         ransac_px)
            t_pair += time.perf_counter() - t1
            found[(i, k)] = (pa, pb)
            ok_pair = 0
            for a, b, xa, xb in ((i, k, pa, pb), (k, i, pb, pa)):
                warp_gt, covisible = gt_correspondences(gt.depths[a], gt.depths[b], gt.cameras.subset([a]),
                                                        gt.cameras.subset([b]), rel_tol=t.occlusion_rel)
                u = torch.from_numpy(xa).round().long()
                u[:, 0].clamp_(0, w - 1)
                u[:, 1].clamp_(0, h - 1)
                err = (warp_gt[u[:, 1], u[:, 0]] - torch.from_numpy(xb)).norm(dim=1)
                vis = covisible[u[:, 1], u[:, 0]]
                good = vis & (err < t.correct_px)
                if a == i:
                    ok_pair = int(good.sum())
                    scored += int(gt.valid[a][u[:, 1], u[:, 0]].sum())
                grid = torch.zeros((h + cell - 1) // cell, (w + cell - 1) // cell, dtype=torch.bool)
                grid[u[good, 1] // cell, u[good, 0] // cell] = True
                area = torch.nn.functional.max_pool2d(covisible[None, None].float(), cell, cell, ceil_mode=True)[0, 0] > 0
                covered += int((grid & area).sum())
                cells += int(area.sum())
            correct.append(ok_pair)
    tracks = join_tracks(found, n)
    pairs = max(len(correct), 1)
    return {"views": n, "correct_per_pair": sum(correct) / pairs,
            "precision_2px": 100.0 * sum(correct) / max(scored, 1), "coverage": 100.0 * covered / max(cells, 1),
            "obs_per_track": float(tracks.num_views.float().mean()) if len(tracks) else float("nan"),
            "time_per_image_s": t_extract, "time_per_pair_s": t_pair / pairs}


SPARSE_COLUMNS = [("views", "views", "{:d}"), ("correct_per_pair", "correct / pair", "{:.0f}"),
                  ("precision_2px", "precision@2px %", "{:.1f}"), ("coverage", "coverage %", "{:.1f}"),
                  ("obs_per_track", "obs / track", "{:.2f}"), ("time_per_image_s", "s / image", "{:.2f}"),
                  ("time_per_pair_s", "s / pair", "{:.2f}")]


COLUMNS = [("views", "views", "{:d}"), ("match_precision_2px", "precision@2px %", "{:.1f}"),
           ("match_coverage", "coverage %", "{:.1f}"), ("median_error_px", "median err px", "{:.2f}"),
           ("time_matching_s", "time s", "{:.1f}"), ("cpu_matching_s", "CPU s", "{:.1f}")]


def markdown_table(rows: dict[str, dict[str, float]], columns=None) -> str:
    """One line per scene plus the mean, in the order of ``COLUMNS``."""
    COLUMNS = columns or globals()["COLUMNS"]
    head = "| scene | " + " | ".join(c[1] for c in COLUMNS) + " |"
    lines = [head, "|" + " --- |" * (len(COLUMNS) + 1)]
    for name, r in rows.items():
        lines.append(f"| {name} | " + " | ".join(fmt.format(r[key]) for key, _, fmt in COLUMNS) + " |")
    if len(rows) > 1:
        mean = {key: sum(r[key] for r in rows.values()) / len(rows) for key, _, _ in COLUMNS}
        lines.append("| **mean** | " + " | ".join(("{:.1f}" if key == "views" else fmt).format(mean[key])
                                                 for key, _, fmt in COLUMNS) + " |")
    return "\n".join(lines)


def run_bench(args) -> int:
    from ggpt.io.scene import read_scene
    from ggpt.matching.stage import MatchConfig

    if args.sparse:
        return run_sparse_bench(args)
    config = MatchConfig(matcher=args.matcher, second=args.second, device=args.device)
    rows = {}
    for path in list_scene_dirs(args.data):
        rows[path.name] = bench_scene(read_scene(path, target_width=args.width), config)
        log.info("matching %s: %s", path.name, rows[path.name])
    print(markdown_table(rows))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"bench": "matching", "matcher": args.matcher, "second": args.second,
                                               "scenes": rows}, indent=2))
    return 0


def run_sparse_bench(args) -> int:
    """One table per sparse matcher, a row per scene (``sparse_scores``)."""
    from ggpt.io.scene import read_scene

    out = {}
    for name in args.sparse:
        rows = {}
        for path in list_scene_dirs(args.data, limit=args.scenes):
            rows[path.name] = sparse_scores(read_scene(path, target_width=args.width), name)
            log.info("sparse %s %s: %s", name, path.name, rows[path.name])
        print(f"\n{name}\n" + markdown_table(rows, SPARSE_COLUMNS))
        out[name] = rows
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"bench": "sparse matching", "scenes": out}, indent=2))
    return 0


def register_bench(sub) -> None:
    """``ggpt bench matching --data DIR [--json FILE]``."""
    p = sub.add_parser("matching", help="dense-matching precision@2px, coverage and time on scenes with ground truth")
    p.add_argument("--data", required=True, help="a scene folder, or a folder of scene folders")
    p.add_argument("--json", help="write the results here")
    p.add_argument("--matcher", default="default",
                   help="matcher name (default = dis + farneback, dis, farneback, roma, romav2, ufm)")
    p.add_argument("--second", default=None, help="a second matcher to ensemble with (cycle-error selection)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--width", type=int, default=518, help="working width the scenes are read at")
    p.add_argument("--sparse", nargs="+", default=None, metavar="NAME",
                   help="score these sparse matchers instead (aliked, disk, xfeat, sift; ggpt.matching.learned)")
    p.add_argument("--scenes", type=int, default=None, help="at most this many scenes of --data (default all)")
    p.set_defaults(func=run_bench)
