"""``ggpt eval PREDICTION SCENE``: align a prediction to a scene's ground truth and print the metrics."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from ggpt.eval.metrics import evaluate_points
from ggpt.eval.table import markdown_table, write_json
from ggpt.io.prior import read_prior
from ggpt.io.scene import read_scene
from ggpt.types import ValidationError

JSON_KEYS = ["auc5", "auc10", "depth_rel", "depth_inlier_1.01", "depth_inlier_1.03", "pose_auc1", "pose_auc5",
             "pose_auc10"]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("eval", help="metrics of a prediction (prior .npz or (N,H,W,3) point-map .npy) against a scene")
    p.add_argument("prediction", type=Path, help="prior-format .npz (points, conf, extrinsics, intrinsics) or .npy point maps")
    p.add_argument("scene", type=Path, help="scene folder with ground truth (depths/, extrinsics.npy, intrinsics.npy)")
    p.add_argument("--json", type=Path, default=None, help="write the metrics here")
    p.set_defaults(func=run)


def load_prediction(path: Path):
    """(points (N,H,W,3), cameras or None) from a prior .npz or a point-map .npy."""
    if path.suffix == ".npz":
        prior = read_prior(path)
        return prior.points, prior.cameras
    if path.suffix == ".npy":
        if not path.exists():
            raise FileNotFoundError(f"prediction {path} does not exist")
        a = np.load(path, allow_pickle=False)
        if a.ndim != 4 or a.shape[-1] != 3 or not np.issubdtype(a.dtype, np.floating):
            raise ValidationError(f"prediction {path}: shape {a.shape} dtype {a.dtype}; expected float (N, H, W, 3)")
        if not np.isfinite(a).all():
            raise ValidationError(f"prediction {path}: {int((~np.isfinite(a)).sum())} non-finite values; expected all finite")
        return torch.from_numpy(a.astype(np.float32)), None
    raise ValidationError(f"prediction {path}: unknown format; expected a prior .npz or a point-map .npy")


def evaluate_file(prediction: Path, scene_dir: Path) -> dict:
    points, cameras = load_prediction(prediction)
    # evaluate at the prediction's resolution (518 wide for the paper's setting)
    scene = read_scene(scene_dir, target_width=points.shape[2], with_prior=False)
    if scene.gt is None:
        raise ValidationError(f"scene {scene_dir}: no ground truth (extrinsics.npy, intrinsics.npy, depths/) to evaluate against")
    if tuple(points.shape[:3]) != tuple(scene.gt.depths.shape):
        raise ValidationError(f"prediction {prediction}: point maps {tuple(points.shape[:3])}; expected "
                              f"{tuple(scene.gt.depths.shape)} (N, H, W) of the scene at working resolution")
    return evaluate_points(points, scene.gt, cameras)


def run(args: argparse.Namespace) -> int:
    metrics = evaluate_file(args.prediction, args.scene)
    out = {k: metrics.get(k) for k in JSON_KEYS}
    print(markdown_table([{"prediction": args.prediction.name, **out}]))
    if args.json:
        write_json(args.json, out)
        print(f"wrote {args.json}")
    return 0
