"""``ggpt reconstruct INPUT --out DIR``: a folder of photos (or a scene folder, or a video) to a refined
cloud, cameras, a COLMAP model, depth maps, a report and what ``ggpt view DIR`` shows.

Everything is ``ggpt.reconstruct(...)`` (``ggpt.reconstruct.api``); this module only maps the options.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    """``ggpt reconstruct`` and its companion ``ggpt view`` (``ggpt.commands.view``)."""
    from ggpt.commands import view

    p = sub.add_parser("reconstruct", help="photos (folder, scene folder or video) -> refined cloud, cameras, "
                                           "COLMAP model, report.html")
    p.add_argument("input", type=Path, help="a folder of images, a scene folder (images/ ...) or a video file")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--prior", default="colmap",
                   help="prior backend: colmap (default, weights-free), file, simulated, vggt, pi3, mapanything, "
                        "da3, or a path to a prior .npz/folder")
    p.add_argument("--prior-file", type=Path, default=None,
                   help="for --prior file: a prior .npz or a custom-eval folder (default: INPUT/prior.npz)")
    p.add_argument("--refine", default=None, choices=["ggpt", "ggpt_baseline", "baseline", "prior"],
                   help="refiner (default: the best shipped one; 'baseline' until GGPT weights ship)")
    p.add_argument("--checkpoint", default=None,
                   help="GGPT weights folder for --refine ggpt / ggpt_baseline (default: the shipped ones)")
    p.add_argument("--baseline-precision", action="store_true",
                   help="--refine baseline: weigh X_s's links by their rays' angle against the prior's error (off by "
                        "default: better on indoor, object and real windows, 0.9 AUC@5 worse outdoors; docs/refinement.md)")
    p.add_argument("--intrinsics", type=Path, default=None,
                   help="known K: (3, 3) for all or (N, 3, 3) per image at the original size, pixel centre (0, 0) "
                        "(.npy/.txt/.json); BA keeps it fixed")
    p.add_argument("--poses", type=Path, default=None,
                   help="known world-to-camera poses (N, 4, 4) or (N, 3, 4) (.npy/.txt/.json); BA is skipped")
    p.add_argument("--max-views", type=int, default=None, help="use at most this many views, evenly spaced")
    p.add_argument("--frames", type=int, default=8, help="frames sampled evenly from a video input (default 8)")
    p.add_argument("--matcher", default=None, choices=["aliked", "disk", "xfeat", "sift"],
                   help="sparse matcher of the colmap prior and of BA's anchors and acceptance test (default: "
                        "ggpt.matching.learned.DEFAULT_MATCHER)")
    p.add_argument("--device", default="cpu", help="device of the prior backend and learned matchers (cpu, cuda)")
    p.add_argument("--width", type=int, default=518, help="working width (default 518, the paper's)")
    p.add_argument("--resume", action="store_true", help="reuse the finished stages in DIR/cache")
    p.add_argument("--no-report", action="store_true", help="do not write report.html")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)
    view.register(sub)


def run(args: argparse.Namespace) -> int:
    from ggpt.reconstruct import ReconstructConfig, reconstruct

    config = ReconstructConfig(prior=args.prior, prior_file=args.prior_file, refine=args.refine,
                               checkpoint=args.checkpoint, baseline_precision=args.baseline_precision,
                               intrinsics=args.intrinsics, poses=args.poses,
                               max_views=args.max_views, frames=args.frames, device=args.device, width=args.width, matcher=args.matcher,
                               resume=args.resume, report=not args.no_report, progress=not args.quiet)
    result = reconstruct(args.input, args.out, config)
    sfm, rec = result.sfm, result.reconstruction
    placed = len(result.inputs.views)
    views = f"{placed} views"
    if result.unregistered:
        views = f"{placed} of {placed + len(result.unregistered)} views placed"
    print(f"{views}, {len(sfm.points)} X_s points, BA "
          f"{'accepted' if sfm.ba_converged else 'not accepted (prior cameras kept)'}, refiner {rec.method}")
    if result.cached:
        print("from the cache: " + ", ".join(result.cached))
    print("time: " + ", ".join(f"{k[5:-2]} {v:.1f} s" for k, v in result.timings.items() if k.startswith("time_")))
    if result.metrics is not None:
        from ggpt.eval.table import markdown_table

        keys = ("auc5", "auc10", "pose_auc5")
        rows = [{"": name, **{k: result.metrics[name].get(k) for k in keys}} for name in ("prior", "refined")]
        print(markdown_table(rows))
    print(f"wrote {args.out}: " + ", ".join(sorted(p.name for p in result.paths.values())))
    return 0
