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


COLUMNS = [("views", "views", "{:d}"), ("match_precision_2px", "precision@2px %", "{:.1f}"),
           ("match_coverage", "coverage %", "{:.1f}"), ("median_error_px", "median err px", "{:.2f}"),
           ("time_matching_s", "time s", "{:.1f}"), ("cpu_matching_s", "CPU s", "{:.1f}")]


def markdown_table(rows: dict[str, dict[str, float]]) -> str:
    """One line per scene plus the mean, in the order of ``COLUMNS``."""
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
    p.set_defaults(func=run_bench)
