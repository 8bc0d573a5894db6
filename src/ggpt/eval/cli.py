"""``ggpt eval PREDICTION SCENE``: align a prediction to a scene's ground truth and print the metrics.

Views are matched by image name (a prediction's ``names``; without them, by order). A scene with
cameras but no ``depths/`` is scored on its poses; the point and depth metrics are n/a (null in JSON).
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ggpt.eval.metrics import evaluate_points, expand_views
from ggpt.eval.table import markdown_table, write_json
from ggpt.io.prior import read_names, read_prior
from ggpt.io.scene import read_scene
from ggpt.types import Cameras, ValidationError

JSON_KEYS = ["auc5", "auc10", "depth_rel", "depth_inlier_1.01", "depth_inlier_1.03", "pose_auc1", "pose_auc5",
             "pose_auc10"]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("eval", help="metrics of a prediction (prior .npz or (N,H,W,3) point-map .npy) against a scene")
    p.add_argument("prediction", type=Path, help="prior-format .npz (points, conf, extrinsics, intrinsics) or .npy point maps")
    p.add_argument("scene", type=Path, help="scene folder with ground truth (depths/, extrinsics.npy, intrinsics.npy)")
    p.add_argument("--json", type=Path, default=None, help="write the metrics here")
    p.set_defaults(func=run)


@dataclass
class Prediction:
    """A prediction read from disk: point maps, cameras (None for a point-map .npy), the views'
    names (None: in the scene's order) and which views it placed (None: all)."""

    points: torch.Tensor
    cameras: Cameras | None
    names: list[str] | None = None
    registered: torch.Tensor | None = None


def load_prediction(path: Path) -> Prediction:
    """A prior-format .npz (``names`` and ``registered`` optional) or a point-map .npy."""
    if not path.exists():
        raise FileNotFoundError(f"prediction {path} does not exist")
    if path.suffix == ".npz":
        prior = read_prior(path)
        return Prediction(prior.points, prior.cameras, read_names(path), prior.registered)
    if path.suffix == ".npy":
        try:
            a = np.load(path, allow_pickle=False)
        except (ValueError, OSError) as exc:
            raise ValidationError(f"prediction {path}: not a readable .npy file ({exc})") from exc
        if a.ndim != 4 or a.shape[-1] != 3 or not np.issubdtype(a.dtype, np.floating):
            raise ValidationError(f"prediction {path}: shape {a.shape} dtype {a.dtype}; expected float (N, H, W, 3)")
        if not np.isfinite(a).all():
            raise ValidationError(f"prediction {path}: {int((~np.isfinite(a)).sum())} non-finite values; expected all finite")
        return Prediction(torch.from_numpy(a.astype(np.float32)), None)
    raise ValidationError(f"prediction {path}: unknown format; expected a prior .npz or a point-map .npy")


def match_views(pred: Prediction, scene_names: list[str], path: Path) -> list[int]:
    """For each predicted view, the index of the scene view of the same name (by order without names)."""
    n = len(pred.points)
    if pred.names is None:
        if n != len(scene_names):
            raise ValidationError(f"prediction {path}: {n} views without names; expected {len(scene_names)}, one "
                                  "per scene image in name order (or a 'names' array to match them by)")
        return list(range(n))
    index = {name: i for i, name in enumerate(scene_names)}
    unknown = [name for name in pred.names if name not in index]
    if unknown:
        raise ValidationError(f"prediction {path}: view {unknown[0]!r} ({len(unknown)} unknown) is not an image of "
                              f"the scene; expected names among {', '.join(scene_names[:4])}"
                              f"{' ...' if len(scene_names) > 4 else ''}")
    return [index[name] for name in pred.names]


def evaluate_file(prediction: Path, scene_dir: Path) -> dict:
    """Metrics of a prediction file against a scene folder's ground truth, views matched by name;
    a scene view the prediction lacks (or did not place) counts as a miss (``ggpt.eval.metrics``).
    ``missing_views`` lists them."""
    pred = load_prediction(prediction)
    # evaluate at the prediction's resolution (518 wide for the paper's setting)
    scene = read_scene(scene_dir, target_width=pred.points.shape[2], with_prior=False)
    if scene.gt is None:
        raise ValidationError(f"scene {scene_dir}: no ground truth (extrinsics.npy, intrinsics.npy) to evaluate "
                              "against")
    if tuple(pred.points.shape[1:3]) != tuple(scene.gt.depths.shape[1:]):
        raise ValidationError(f"prediction {prediction}: point maps {tuple(pred.points.shape[:3])}; expected "
                              f"{tuple(scene.gt.depths.shape)} (N, H, W) of the scene at working resolution")
    idx = match_views(pred, scene.views.names, prediction)
    placed = [k for k in range(len(idx)) if pred.registered is None or bool(pred.registered[k])]
    cams = None if pred.cameras is None else pred.cameras.subset(placed)
    points, cameras, present = expand_views(pred.points[placed], cams, [idx[k] for k in placed], len(scene.views))
    metrics = evaluate_points(points, scene.gt, cameras, present=present)
    metrics["missing_views"] = [name for name, p in zip(scene.views.names, present.tolist()) if not p]
    return metrics


def run(args: argparse.Namespace) -> int:
    metrics = evaluate_file(args.prediction, args.scene)
    out = {k: metrics.get(k) for k in JSON_KEYS}
    print(markdown_table([{"prediction": args.prediction.name, **out}]))
    if metrics["missing_views"]:
        missing = metrics["missing_views"]
        print(f"{len(missing)} ground-truth view(s) missing from the prediction, scored as failures: "
              + ", ".join(missing))
    if all(out[k] is None for k in JSON_KEYS if not k.startswith("pose_")):
        print(f"no ground-truth depth in {args.scene}: point and depth metrics n/a")
    if args.json:
        write_json(args.json, out)
        print(f"wrote {args.json}")
    return 0
