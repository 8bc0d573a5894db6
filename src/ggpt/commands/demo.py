"""``ggpt demo``: run every stage that exists on the embedded sample scene and print what it measured."""

from __future__ import annotations

import argparse
from importlib import resources
from pathlib import Path

from ggpt.eval.metrics import evaluate_points, evaluate_sparse, first_observations
from ggpt.eval.table import markdown_table, write_json

DENSE_KEYS = ("auc5", "auc10", "depth_rel", "depth_inlier_1.03", "pose_auc1", "pose_auc5")


def sample_dir() -> Path:
    """The embedded sample scene shipped inside the package."""
    return Path(str(resources.files("ggpt") / "data" / "sample"))


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="run the pipeline on the embedded sample scene and print measured metrics")
    p.add_argument("--out", type=Path, default=Path("ggpt-demo"), help="output folder (default ./ggpt-demo)")
    p.add_argument("--refine", default="baseline", choices=["prior", "baseline", "ggpt", "ggpt_baseline"],
                   help="refiner")
    p.add_argument("--checkpoint", default=None,
                   help="GGPT weights for --refine ggpt / ggpt_baseline (default: the shipped ones for that input)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ggpt.io.scene import read_scene
    from ggpt.pipeline import PipelineConfig, reconstruct, write_outputs
    from ggpt.refine.api import GGPT_INPUTS
    from ggpt.types import ValidationError

    if args.refine in GGPT_INPUTS and not args.checkpoint:  # checked before any stage runs
        from ggpt.weights import shipped_checkpoint_for

        args.checkpoint = shipped_checkpoint_for(GGPT_INPUTS[args.refine])
        if args.checkpoint is None:
            raise ValidationError(f"--refine {args.refine} needs --checkpoint DIR: no trained GGPT weights for its "
                                  "input ship with this version (use --refine baseline, the default)")
    root = sample_dir()
    scene = read_scene(root)
    print(f"sample scene: {len(scene)} views at {scene.views.width}x{scene.views.height} from {root}")
    result = reconstruct(scene.views, scene.prior, PipelineConfig(refine=args.refine, checkpoint=args.checkpoint))
    sfm, rec = result.sfm, result.reconstruction
    rows = [
        {"stage": "prior", **_dense(evaluate_points(scene.prior.points, scene.gt, scene.prior.cameras))},
        {"stage": f"refined ({rec.method})", **_dense(evaluate_points(rec.points, scene.gt, rec.cameras))},
    ]
    print("\nDense point maps against ground truth (percent):")
    print(markdown_table(rows))
    view, pix = first_observations(sfm.obs_point, sfm.obs_view, sfm.obs_pixel, len(sfm.points))
    sparse = evaluate_sparse(sfm.points, view, pix, scene.gt)
    cover = float(sfm.guidance_mask.float().mean() * 100)
    print(f"\nX_s: {len(sfm.points)} points covering {cover:.1f} % of the pixels; accuracy@1cm "
          f"{sparse['accuracy_1cm']:.1f} %, @5cm {sparse['accuracy_5cm']:.1f} %; BA "
          f"{'accepted' if sfm.ba_converged else 'not accepted (prior cameras kept)'}")
    for r in sfm.ba_report.get("grounding_rounds", []):
        print(f"  round {r['round'] + 1}: BA {r['ba_decision']} ({r['ba_reason']})")
    print("time: " + ", ".join(f"{k[5:-2]} {v:.1f} s" for k, v in result.timings.items() if k.startswith("time_")))
    paths = write_outputs(result, scene.views, args.out)
    write_json(args.out / "metrics.json", {"dense": rows, "sparse": sparse, "xs_pixel_coverage": cover,
                                           "timings": result.timings})
    print(f"\nwrote {', '.join(str(p) for p in paths.values())} and {args.out / 'metrics.json'}")
    return 0


def _dense(m: dict) -> dict:
    return {k: m[k] for k in DENSE_KEYS}
