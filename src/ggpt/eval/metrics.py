"""Evaluation metrics exactly as the paper's supplementary C.3 and D.

- Point AUC@tau: recall of per-pixel Euclidean error at integer thresholds 1..tau cm, averaged.
- Depth: absolute relative error and inlier ratio max(d/d*, d*/d) < 1.01 / 1.03.
- Camera AUC@1/5/10 deg: over all view pairs, error = max(rotation angle, translation-direction
  angle) of the relative pose; recall at integer thresholds 1..tau deg, averaged (the
  histogram-cumsum form of the VGGT / MapAnything evaluation code).
- A ground-truth view the prediction lacks (``present`` False) is a miss: its pixels and the pose
  pairs it is in count as failures, its depth as 0, so leaving a view out never raises a score.
- Without ground-truth depth (cameras only) the point and depth metrics are None.
- SfM accuracy / completeness at a threshold: nearest neighbours both ways (cKDTree).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from ggpt.geometry.align import Sim3, apply_sim3, robust_sim3
from ggpt.geometry.camera import transform_points
from ggpt.geometry.rotation import angle_between, rotation_angle
from ggpt.types import Cameras, GroundTruth


def auc(errors: Tensor | np.ndarray, tau: int, unit: float = 1.0) -> float:
    """AUC@tau in percent: mean over k = 1..tau of the share of errors below k * unit.

    Args:
        errors: (P,) errors (non-finite entries count as failures).
        tau: the largest integer threshold.
        unit: size of one threshold step in the errors' unit (0.01 for cm on metre errors).
    """
    e = torch.as_tensor(errors, dtype=torch.float64).reshape(-1)
    if e.numel() == 0:
        return float("nan")
    e = torch.where(torch.isfinite(e), e, torch.full_like(e, float("inf")))
    thresholds = torch.arange(1, tau + 1, dtype=torch.float64) * unit
    recall = (e[None, :] < thresholds[:, None]).double().mean(dim=1)
    return float(recall.mean() * 100.0)


def point_errors(pred: Tensor, gt: Tensor, valid: Tensor) -> Tensor:
    """(P,) Euclidean errors of aligned predicted points at valid ground-truth pixels."""
    return (pred[valid] - gt[valid]).norm(dim=-1)


DEPTH_KEYS = ("depth_rel", "depth_inlier_1.01", "depth_inlier_1.03")


def depth_metrics(pred_depth: Tensor, gt_depth: Tensor, valid: Tensor) -> dict[str, float]:
    """Rel (percent) and inlier ratios at 1.01 / 1.03 (percent) over valid pixels with positive prediction."""
    d, g = pred_depth[valid].double(), gt_depth[valid].double()
    rel = ((d - g).abs() / g)
    ratio = torch.maximum(d / g, g / d)
    ratio = torch.where(d > 0, ratio, torch.full_like(ratio, float("inf")))
    return {"depth_rel": float(rel.mean() * 100), "depth_inlier_1.01": float((ratio < 1.01).double().mean() * 100),
            "depth_inlier_1.03": float((ratio < 1.03).double().mean() * 100)}


def relative_pose_errors(pred_ext: Tensor, gt_ext: Tensor, ambiguous_direction: bool = True) -> tuple[Tensor, Tensor]:
    """Rotation and translation-direction errors (degrees) of relative poses over all pairs i < j.

    The relative pose of pair (i, j) maps camera i to camera j: E_j @ E_i^-1. With
    ``ambiguous_direction`` the translation angle is min(a, 180 - a), as in the VGGT evaluation.

    Returns:
        (P,) rotation errors and (P,) translation-direction errors for P = N (N - 1) / 2 pairs.
    """
    n = pred_ext.shape[0]
    i, j = torch.triu_indices(n, n, offset=1)

    def rel(E: Tensor) -> Tensor:
        E = E.double()
        return E[j] @ torch.linalg.inv(E[i])

    rp, rg = rel(pred_ext), rel(gt_ext)
    r_err = rotation_angle(rp[:, :3, :3].transpose(1, 2) @ rg[:, :3, :3])
    t_err = angle_between(rp[:, :3, 3], rg[:, :3, 3])
    if ambiguous_direction:
        t_err = torch.minimum(t_err, 180.0 - t_err)
    return r_err, t_err


def pose_auc(pred: Cameras, gt: Cameras, taus: tuple[int, ...] = (1, 5, 10),
             present: Tensor | None = None) -> dict[str, float]:
    """Camera AUC@tau (percent) for every tau, keys ``pose_auc{tau}``.

    ``present``: (N,) bool, the views the prediction has; a pair with a missing view is a failure.
    """
    r, t = relative_pose_errors(pred.extrinsics, gt.extrinsics)
    err = torch.maximum(r, t)
    if present is not None:
        n = len(present)
        i, j = torch.triu_indices(n, n, offset=1)
        err = torch.where(present[i] & present[j], err, torch.full_like(err, float("inf")))
    return {f"pose_auc{tau}": auc(err, tau) for tau in taus}


def accuracy_completeness(pred: Tensor | np.ndarray, gt: Tensor | np.ndarray, threshold: float) -> tuple[float, float]:
    """SfM accuracy and completeness (percent) at ``threshold``.

    Accuracy: share of predicted points within ``threshold`` of their nearest ground-truth point.
    Completeness: share of ground-truth points within ``threshold`` of their nearest prediction.
    """
    from scipy.spatial import cKDTree

    p = np.asarray(pred, dtype=np.float64).reshape(-1, 3)
    g = np.asarray(gt, dtype=np.float64).reshape(-1, 3)
    if len(p) == 0 or len(g) == 0:
        return 0.0, 0.0
    d_pg, _ = cKDTree(g).query(p, k=1, workers=-1)
    d_gp, _ = cKDTree(p).query(g, k=1, workers=-1)
    return float((d_pg < threshold).mean() * 100), float((d_gp < threshold).mean() * 100)


@dataclass
class AlignedPrediction:
    """A prediction brought into the metric ground-truth frame."""

    points: Tensor  # (N, H, W, 3)
    extrinsics: Tensor | None  # (N, 4, 4) in the ground-truth frame, metric
    sim: Sim3


def align_to_gt(points: Tensor, gt: GroundTruth, extrinsics: Tensor | None = None, robust: bool = True,
                max_error: float = 0.03, min_inlier_ratio: float = 0.8,
                present: Tensor | None = None) -> AlignedPrediction:
    """Similarity-align predicted point maps (N, H, W, 3) to ground truth on valid pixels (of the
    ``present`` (N,) views only, when given)."""
    valid = gt.valid if present is None else gt.valid & present[:, None, None]
    gt_pts = gt.points()
    if robust:
        sim = robust_sim3(points[valid], gt_pts[valid], max_error=max_error, min_inlier_ratio=min_inlier_ratio)
    else:
        from ggpt.geometry.align import umeyama

        sim = umeyama(points[valid], gt_pts[valid])
    aligned = apply_sim3(sim, points)
    ext = sim.transform_extrinsics(extrinsics) if extrinsics is not None else None
    return AlignedPrediction(aligned, ext, sim)


def evaluate_points(points: Tensor, gt: GroundTruth, cameras: Cameras | None = None,
                    taus: tuple[int, ...] = (5, 10), present: Tensor | None = None) -> dict[str, float | None]:
    """All metrics of a dense prediction against ground truth (percent; None where undefined).

    Points are aligned by robust Sim3. Depth is the z of each aligned pixel point in its own
    (aligned) predicted camera; without cameras the ground-truth cameras are used. Pose AUC needs
    predicted cameras; point and depth metrics need ground-truth depth.

    Args:
        points: (N, H, W, 3) at the ground truth's views (a missing view's maps are ignored).
        present: (N,) bool, the views the prediction has (None: all); see the module docstring.
    """
    n, h, w, _ = points.shape
    present = torch.ones(n, dtype=torch.bool) if present is None else present.bool()
    out: dict[str, float | None] = dict.fromkeys([f"auc{tau}" for tau in taus] + list(DEPTH_KEYS))
    out |= {"pose_auc1": None, "pose_auc5": None, "pose_auc10": None, "sim3_inlier_ratio": None,
            "median_error_cm": None}
    valid = gt.valid
    if bool((valid & present[:, None, None]).any()):
        al = align_to_gt(points, gt, cameras.extrinsics if cameras is not None else None, present=present)
        here = present[:, None, None].expand(n, h, w)
        err = (al.points - gt.points()).norm(dim=-1)
        err = torch.where(here, err, torch.full_like(err, float("inf")))[valid]
        out.update({f"auc{tau}": auc(err, tau, unit=0.01) for tau in taus})
        ext = al.extrinsics if al.extrinsics is not None else gt.cameras.extrinsics
        depth = transform_points(ext, al.points.reshape(n, -1, 3))[..., 2].reshape(n, h, w)
        out.update(depth_metrics(torch.where(here, depth, torch.zeros_like(depth)), gt.depths, valid))
        out["sim3_inlier_ratio"] = al.sim.inlier_ratio * 100
        out["median_error_cm"] = float(err.median() * 100) if err.numel() else None
    if cameras is not None:
        out.update(pose_auc(cameras, gt.cameras, present=present))
    return out


def expand_views(points: Tensor, cameras: Cameras | None, idx: list[int],
                 n: int) -> tuple[Tensor, Cameras | None, Tensor]:
    """A prediction of views ``idx`` of ``n`` at all ``n`` (missing views: NaN points, identity
    camera), with its (n,) ``present`` mask for ``evaluate_points``."""
    present = torch.zeros(n, dtype=torch.bool)
    present[idx] = True
    full = torch.full((n, *points.shape[1:]), float("nan"), dtype=points.dtype)
    full[idx] = points
    if cameras is None:
        return full, None, present
    ext, K = torch.eye(4).repeat(n, 1, 1), cameras.intrinsics[:1].repeat(n, 1, 1)
    ext[idx], K[idx] = cameras.extrinsics, cameras.intrinsics
    return full, Cameras(ext, K, cameras.width, cameras.height), present


def evaluate_prior(prior, gt: GroundTruth, taus: tuple[int, ...] = (5, 10)) -> dict[str, float | None]:
    """``evaluate_points`` for a ``Prior`` (its point maps and its cameras)."""
    return evaluate_points(prior.points, gt, prior.cameras, taus)


def first_observations(obs_point: Tensor, obs_view: Tensor, obs_pixel: Tensor, num_points: int) -> tuple[Tensor, Tensor]:
    """The first observation (view (M,), rounded pixel (M, 2) long) of each of ``num_points`` points."""
    order = torch.argsort(obs_point * (obs_view.max() + 1 if obs_view.numel() else 1) + obs_view, stable=True)
    op = obs_point[order]
    first = torch.ones_like(op, dtype=torch.bool)
    first[1:] = op[1:] != op[:-1]
    idx = order[first]
    view = torch.full((num_points,), -1, dtype=torch.long)
    pix = torch.zeros(num_points, 2, dtype=torch.long)
    view[obs_point[idx]] = obs_view[idx]
    pix[obs_point[idx]] = obs_pixel[idx].round().long()
    return view, pix


def evaluate_sparse(points: Tensor, view: Tensor, pixel: Tensor, gt: GroundTruth,
                    thresholds: tuple[float, ...] = (0.01, 0.05), max_gt_points: int = 400_000,
                    seed: int = 0) -> dict[str, float]:
    """Accuracy / completeness (percent) of a sparse cloud in an arbitrary similarity frame.

    The cloud is aligned to the metric ground truth by robust Sim3 between each point and the
    ground-truth point at its pixel (``view`` (M,), ``pixel`` (M, 2) long (x, y); view -1 = none),
    then scored by nearest neighbours against the ground-truth cloud of all valid pixels.
    Keys: ``accuracy_{t}cm``, ``completeness_{t}cm``, ``num_points``.
    """
    n, h, w = gt.depths.shape
    ok = (view >= 0) & (pixel[:, 0] >= 0) & (pixel[:, 0] < w) & (pixel[:, 1] >= 0) & (pixel[:, 1] < h)
    v, px = view.clamp_min(0), pixel
    ok &= gt.valid[v, px[:, 1].clamp(0, h - 1), px[:, 0].clamp(0, w - 1)]
    out: dict[str, float] = {"num_points": float(len(points))}
    gt_pts = gt.points()
    if int(ok.sum()) < 3:
        return out | {f"{k}_{round(t * 100)}cm": 0.0 for t in thresholds for k in ("accuracy", "completeness")}
    target = gt_pts[v[ok], px[ok, 1], px[ok, 0]]
    sim = robust_sim3(points[ok], target)
    aligned = apply_sim3(sim, points)
    cloud = gt_pts[gt.valid]
    if len(cloud) > max_gt_points:
        g = torch.Generator().manual_seed(seed)
        cloud = cloud[torch.randperm(len(cloud), generator=g)[:max_gt_points]]
    for t in thresholds:
        acc, comp = accuracy_completeness(aligned.numpy(), cloud.numpy(), t)
        out[f"accuracy_{round(t * 100)}cm"] = acc
        out[f"completeness_{round(t * 100)}cm"] = comp
    return out
