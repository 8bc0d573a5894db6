"""``ggpt sfm SCENE --out DIR``: dense matching, sparse BA and batched DLT on one scene folder.

Writes ``sfm_points.ply`` (X_s with colours), ``sparse/`` (a COLMAP model at the original image
size), ``guidance.npz`` (X_s, its observations, the guidance maps and the BA cameras) and
``sfm.json`` (timings, BA status, counts).
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from ggpt.io.sfm import write_sfm
from ggpt.types import ValidationError

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sfm", help="sparse BA + batched DLT: refined cameras and the sparse cloud X_s of a scene")
    p.add_argument("scene", type=Path, help="scene folder with images/ and prior.npz")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--width", type=int, default=518, help="working width (the prior's; default 518)")
    p.add_argument("--matcher", default="default",
                   help="matcher name (default = dis + farneback, dis, farneback, roma, romav2, ufm)")
    p.add_argument("--second", default=None, help="a second matcher to ensemble with")
    p.add_argument("--sparse-init", action="store_true",
                   help="correct the prior's starting warps by SIFT matches + PnP first (ggpt.matching.sparse)")
    p.add_argument("--shift-search", choices=["phase", "ncc"], default=None,
                   help="how the flows' starting warp is shifted globally: phase correlation (default) or an NCC "
                        "search over +-48 px (narrow fields of view; docs/grounding.md)")
    p.add_argument("--shallow-focal-prior", type=float, default=0.0, metavar="SIGMA",
                   help="refine the focal under a Gaussian prior of this relative std where only the depth relief "
                        "keeps it fixed (0, the default: fixed); helped real captures whose stated focal is a few "
                        "percent off, hurt synthetic shallow objects (docs/grounding.md)")
    p.add_argument("--pairs", choices=["auto", "all"], default="auto",
                   help="auto: each view matched to its --partners best views by the prior's co-visibility "
                        "(every pair up to 8 views); all: every pair")
    p.add_argument("--partners", type=int, default=None,
                   help="views each view is matched to with --pairs auto (default: MatchConfig.partners, 6)")
    p.add_argument("--pair-rank", choices=["overlap", "coverage"], default="overlap",
                   help="partners: the most overlapping views, or those that make the most pixels triangulable")
    p.add_argument("--pair-degree", choices=["union", "bounded"], default=None,
                   help="union: every pair some view chose; bounded: about --partners pairs a view "
                        "(default: MatchConfig.pair_degree)")
    p.add_argument("--anchors", type=int, default=2048, help="BA anchors per view (n_BA)")
    p.add_argument("--saliency", default="harris", help="anchor saliency backend (harris, shi_tomasi, superpoint)")
    p.add_argument("--camera-model", default="SIMPLE_PINHOLE", choices=["SIMPLE_PINHOLE", "PINHOLE"])
    p.add_argument("--per-view-cameras", action="store_true", help="one intrinsics per view instead of shared")
    p.add_argument("--no-ba", action="store_true", help="triangulate with the prior's cameras")
    p.add_argument("--colmap-max-points", type=int, default=200000,
                   help="points written to the COLMAP model (a seeded random subset; the PLY has all)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ggpt.io.scene import read_scene
    from ggpt.matching import MatchConfig
    from ggpt.pipeline import ground
    from ggpt.sfm.anchors import AnchorConfig
    from ggpt.sfm.bundle_adjustment import BAConfig
    from ggpt.sfm.pipeline import SfMConfig

    scene = read_scene(args.scene, target_width=args.width)
    if scene.prior is None:
        raise ValidationError(f"scene {args.scene}: no prior.npz; run a prior first (SfM starts from its cameras)")
    config = SfMConfig(anchors=AnchorConfig(per_view=args.anchors, saliency=args.saliency),
                       ba=BAConfig(camera_model=args.camera_model, shared_camera=not args.per_view_cameras),
                       run_ba=not args.no_ba, shallow_focal_prior=args.shallow_focal_prior)
    match = MatchConfig(matcher=args.matcher, second=args.second, sparse_init=args.sparse_init, pairs=args.pairs,
                        pair_rank=args.pair_rank)
    if args.partners is not None:
        match.partners = args.partners
    if args.pair_degree is not None:
        match.pair_degree = args.pair_degree
    if args.shift_search is not None:
        match = match.with_shift_search(args.shift_search)
    g = ground(scene.views, scene.prior, match, config)
    res, t_match = g.sfm, g.timings["time_matching_s"]
    total = t_match + g.timings["time_sfm_s"]  # matching + BA + DLT + guidance, like ``ggpt bench sfm``
    write_sfm(args.out, res, scene.views.names, scene.views.original_sizes, args.colmap_max_points,
              {"time_match_s": t_match, "time_sfm_s": g.timings["time_sfm_s"], "time_total_s": total,
               "grounding_rounds": g.timings["grounding_rounds"], "matched_pairs": g.timings["matched_pairs"]})
    log.info("ggpt sfm: %d points, BA %s, %.1f s (matching %.1f s); wrote %s", len(res.points),
             "accepted" if res.ba_converged else "not accepted (prior cameras kept)", total, t_match, args.out)
    return 0
