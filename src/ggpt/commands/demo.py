"""``ggpt demo``: ``ggpt reconstruct`` on the embedded sample scene (its simulated prior file, its ground
truth) and the metrics it measured.

It is ``ggpt.reconstruct(sample, OUT, prior="file", refine=...)``: the same stages and the same
outputs (``ggpt_points.ply``, ``cameras.json``, ``report.html``, ``metrics.json``, ...).
"""

from __future__ import annotations

import argparse
from importlib import resources
from pathlib import Path

DENSE_KEYS = ("auc5", "auc10", "depth_rel", "depth_inlier_1.03", "pose_auc1", "pose_auc5")


def sample_dir() -> Path:
    """The embedded sample scene shipped inside the package."""
    return Path(str(resources.files("ggpt") / "data" / "sample"))


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="ggpt reconstruct on the embedded sample scene; prints the measured metrics")
    p.add_argument("--out", type=Path, default=Path("ggpt-demo"), help="output folder (default ./ggpt-demo)")
    p.add_argument("--refine", default="baseline", choices=["prior", "baseline", "ggpt", "ggpt_baseline"],
                   help="refiner (default: baseline)")
    p.add_argument("--checkpoint", default=None,
                   help="GGPT weights for --refine ggpt / ggpt_baseline (default: the shipped ones for that input)")
    p.add_argument("--width", type=int, default=518, help="working width (default 518, the paper's)")
    p.add_argument("--resume", action="store_true", help="reuse the finished stages in OUT/cache")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ggpt.eval.table import markdown_table
    from ggpt.reconstruct import reconstruct

    root = sample_dir()
    result = reconstruct(root, args.out, prior="file", refine=args.refine, checkpoint=args.checkpoint,
                         width=args.width, resume=args.resume, progress=not args.quiet)
    views, sfm, rec = result.inputs.views, result.sfm, result.reconstruction
    print(f"sample scene: {len(views)} views at {views.width}x{views.height} from {root}")
    rows = [{"stage": "prior", **{k: result.metrics["prior"][k] for k in DENSE_KEYS}},
            {"stage": f"refined ({rec.method})", **{k: result.metrics["refined"][k] for k in DENSE_KEYS}}]
    print("\nDense point maps against ground truth (percent):")
    print(markdown_table(rows))
    sparse = result.metrics["sparse"]
    cover = float(sfm.guidance_mask.float().mean() * 100)
    print(f"\nX_s: {len(sfm.points)} points covering {cover:.1f} % of the pixels; accuracy@1cm "
          f"{sparse['accuracy_1cm']:.1f} %, @5cm {sparse['accuracy_5cm']:.1f} %; BA "
          f"{'accepted' if sfm.ba_converged else 'not accepted (prior cameras kept)'}")
    for r in result.rounds:
        print(f"  round {r['round'] + 1}: BA {r['ba_decision']} ({r['ba_reason']})")
    if result.cached:
        print("from the cache: " + ", ".join(result.cached))
    print("time: " + ", ".join(f"{k[5:-2]} {v:.1f} s" for k, v in result.timings.items() if k.startswith("time_")))
    print(f"\nwrote {args.out}: " + ", ".join(sorted(p.name for p in result.paths.values())))
    return 0
