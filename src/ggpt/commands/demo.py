"""``ggpt demo``: run every stage that exists on the embedded sample scene and print what it measured."""

from __future__ import annotations

import argparse
from importlib import resources
from pathlib import Path

from ggpt.eval.metrics import evaluate_prior
from ggpt.eval.table import markdown_table


def sample_dir() -> Path:
    """The embedded sample scene shipped inside the package."""
    return Path(str(resources.files("ggpt") / "data" / "sample"))


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="run the pipeline on the embedded sample scene and print measured metrics")
    p.add_argument("--out", type=Path, default=Path("ggpt-demo"), help="output folder")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ggpt.io.scene import read_scene

    root = sample_dir()
    if not (root / "images").is_dir():
        print("ggpt demo: the embedded sample scene is not built yet (it comes with the synthetic world, issue 3).")
        print("Nothing was run and nothing was measured.")
        return 0
    scene = read_scene(root)
    print(f"sample scene: {len(scene)} views at {scene.views.width}x{scene.views.height} from {root}")
    rows = []
    if scene.prior is not None and scene.gt is not None:
        rows.append({"stage": "prior", **_keep(evaluate_prior(scene.prior, scene.gt))})
    print(markdown_table(rows))
    return 0


def _keep(m: dict) -> dict:
    return {k: m[k] for k in ("auc5", "auc10", "depth_rel", "depth_inlier_1.03", "pose_auc5") if k in m}
