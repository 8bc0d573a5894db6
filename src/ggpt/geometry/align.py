"""Similarity alignment: weighted Umeyama and robust Sim3 through pycolmap."""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

log = logging.getLogger(__name__)


@dataclass
class Sim3:
    """x -> scale * R @ x + t."""

    scale: float
    R: Tensor  # (3, 3)
    t: Tensor  # (3,)
    inlier_ratio: float = 1.0
    robust: bool = False

    def matrix(self) -> Tensor:
        """(4, 4) homogeneous matrix of the similarity."""
        M = torch.eye(4, dtype=self.R.dtype)
        M[:3, :3] = self.scale * self.R
        M[:3, 3] = self.t
        return M

    def inverse(self) -> "Sim3":
        Rinv = self.R.T
        return Sim3(1.0 / self.scale, Rinv, -(Rinv @ self.t) / self.scale, self.inlier_ratio, self.robust)

    def transform_extrinsics(self, extrinsics: Tensor) -> Tensor:
        """World-to-camera (N, 4, 4) in the old world into the new world x' = s R x + t.

        The rotation is exact; the translation is scaled so that the camera centres move with the points.
        """
        inv = self.inverse()
        M = inv.matrix().to(extrinsics)
        out = extrinsics @ M
        out[:, :3, :3] = out[:, :3, :3] * self.scale
        out[:, :3, 3] = out[:, :3, 3] * self.scale
        return out


def apply_sim3(sim: Sim3, points: Tensor) -> Tensor:
    """(..., 3) points under the similarity."""
    return sim.scale * points @ sim.R.to(points).T + sim.t.to(points)


def umeyama(src: Tensor, dst: Tensor, weights: Tensor | None = None, with_scale: bool = True) -> Sim3:
    """Least-squares similarity dst ~ s R src + t (Umeyama 1991), optionally weighted.

    Args:
        src: (P, 3).
        dst: (P, 3).
        weights: (P,) non-negative, or None for uniform.
    Returns:
        the Sim3 that maps src onto dst.
    """
    src64, dst64 = src.double(), dst.double()
    w = torch.ones(src.shape[0], dtype=torch.float64) if weights is None else weights.double().clamp_min(0)
    if src.shape[0] < 3 or w.sum() <= 0:
        raise ValueError(f"umeyama needs at least 3 weighted correspondences, got {src.shape[0]}")
    w = w / w.sum()
    mu_s = (w[:, None] * src64).sum(0)
    mu_d = (w[:, None] * dst64).sum(0)
    xs = src64 - mu_s
    xd = dst64 - mu_d
    cov = (w[:, None] * xd).T @ xs
    U, S, Vh = torch.linalg.svd(cov)
    D = torch.eye(3, dtype=torch.float64)
    if torch.det(U) * torch.det(Vh) < 0:
        D[2, 2] = -1
    R = U @ D @ Vh
    var_s = (w * (xs ** 2).sum(1)).sum()
    s = float((S * D.diagonal()).sum() / var_s) if with_scale else 1.0
    t = mu_d - s * R @ mu_s
    return Sim3(s, R.float(), t.float())


RESTARTS = 8  # robust_sim3: independent LO-RANSAC runs, the one with the most inliers kept


def robust_sim3(src: Tensor, dst: Tensor, max_error: float = 0.03, min_inlier_ratio: float = 0.8,
                max_points: int = 200_000, seed: int = 0, restarts: int = RESTARTS) -> Sim3:
    """Robust similarity dst ~ s R src + t by LO-RANSAC (pycolmap ``estimate_sim3d_robust``).

    The paper's evaluation options: inlier threshold ``max_error`` (3 cm, in dst units) and
    ``min_inlier_ratio`` 0.8. pycolmap caps the number of RANSAC trials by that assumed ratio
    (about 40 at 0.8), so where the true share of 3 cm inliers is far lower, as for a prior or a
    refined walk-through (20-25 %), one run rarely draws a clean sample and its local optimisation
    ends in one of several models. So the estimate is ``restarts`` such runs with seeds ``seed``,
    ``seed + 1``, ... and the one with the most inliers (RANSAC's own score) is kept
    (docs/decisions.md#alignment-restarts). Falls back to plain Umeyama with a warning when
    pycolmap finds no model. At most ``max_points`` random correspondences are used, for speed
    (about 0.5 s a run at 200,000).
    """
    import pycolmap

    if restarts < 1:
        raise ValueError(f"robust_sim3: restarts must be at least 1, got {restarts}")
    if src.shape[0] > max_points:
        g = torch.Generator().manual_seed(seed)
        idx = torch.randperm(src.shape[0], generator=g)[:max_points]
        src, dst = src[idx], dst[idx]
    s_np = src.double().cpu().numpy()
    d_np = dst.double().cpu().numpy()
    best, best_inliers = None, -1
    for run in range(restarts):
        opts = pycolmap.RANSACOptions()
        opts.max_error = max_error
        opts.min_inlier_ratio = min_inlier_ratio
        if hasattr(opts, "random_seed"):
            opts.random_seed = seed + run
        result = pycolmap.estimate_sim3d_robust(s_np, d_np, opts)
        sim = result.get("tgt_from_src") if isinstance(result, dict) else result
        if sim is None:
            continue
        inliers = _count_inliers(sim, result, s_np, d_np, max_error)
        if inliers > best_inliers:
            best, best_inliers = sim, inliers
    if best is None:
        log.warning("robust Sim3 found no model (max error %.3g, min inlier ratio %.2f); falling back to Umeyama",
                    max_error, min_inlier_ratio)
        return umeyama(src, dst)
    R = torch.from_numpy(np.asarray(best.rotation.matrix())).float()
    t = torch.from_numpy(np.asarray(best.translation)).float()
    out = Sim3(float(best.scale), R, t, robust=True)
    err = (apply_sim3(out, src.float()) - dst.float()).norm(dim=-1)
    out.inlier_ratio = float((err < max_error).float().mean())
    return out


def _count_inliers(sim, result, src: np.ndarray, dst: np.ndarray, max_error: float) -> int:
    """Inliers of one run: pycolmap's count where it reports one, else counted here."""
    if isinstance(result, dict) and result.get("num_inliers") is not None:
        return int(result["num_inliers"])
    R, t = np.asarray(sim.rotation.matrix()), np.asarray(sim.translation)
    return int((np.linalg.norm(float(sim.scale) * src @ R.T + t - dst, axis=1) < max_error).sum())
