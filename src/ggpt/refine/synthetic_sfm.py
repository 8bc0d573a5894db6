"""A synthetic stand-in for the SfM stage, for benchmarks and tests when ``ggpt.sfm`` is not available.

It is *not* an SfM: it reads the ground truth. X_s is the ground-truth point of a random subset of
textured pixels (gradient magnitude above the view's median) whose point is seen, unoccluded, by at
least two views (depth-tested against the other views' ground-truth depth), with per-point isotropic
Gaussian noise whose 3D RMS is drawn in [0.5, 1] cm, plus a small share of gross outliers (5-20 cm).
Everything is then moved into the prior's frame by the Umeyama similarity of the ground truth to the
prior on valid pixels (where SfM initialised from the prior would put it). The cameras are the ground
truth moved the same way (as if BA had converged exactly). The guidance map is made as the paper
makes it: project X_s into each view that sees it, round, average per pixel.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from ggpt.geometry.align import apply_sim3, umeyama
from ggpt.geometry.camera import project
from ggpt.types import GroundTruth, Prior, SfMResult, Views


@dataclass
class SyntheticSfMConfig:
    """Density and noise of the synthetic X_s."""

    points_per_view: int = 4000  # anchors kept per view (after the texture and visibility tests)
    noise_min: float = 0.005  # metres, 3D RMS of the noise, drawn per point in [noise_min, noise_max]
    noise_max: float = 0.010
    outlier_ratio: float = 0.01  # share of points moved 5-20 cm in a random direction
    depth_tolerance: float = 0.01  # relative depth agreement that counts as "seen" by another view
    seed: int = 0


def synthetic_sfm(gt: GroundTruth, prior: Prior, views: Views,
                  config: SyntheticSfMConfig = SyntheticSfMConfig()) -> SfMResult:
    """A synthetic SfMResult in the prior's frame (see the module docstring)."""
    rng = np.random.default_rng(config.seed)
    n, h, w = gt.depths.shape
    gt_pts = gt.points()
    valid = gt.valid
    score = _gradient_magnitude(views.gray())
    textured = score > score.flatten(1).median(dim=1).values[:, None, None]
    seen = _views_seeing(gt_pts, gt)
    eligible = valid & textured & (seen >= 2)

    anchors = []
    for i in range(n):
        pix = eligible[i].flatten().nonzero()[:, 0].numpy()
        take = rng.choice(pix, size=min(config.points_per_view, pix.size), replace=False)
        anchors.append(torch.from_numpy(np.sort(take)) + i * h * w)
    flat = torch.cat(anchors)
    X = gt_pts.reshape(-1, 3)[flat].double()
    m = X.shape[0]
    sigma = rng.uniform(config.noise_min, config.noise_max, m) / np.sqrt(3.0)
    X = X + torch.from_numpy(rng.standard_normal((m, 3)) * sigma[:, None])
    out = rng.random(m) < config.outlier_ratio
    d = rng.standard_normal((int(out.sum()), 3))
    d = d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(0.05, 0.20, (len(d), 1))
    X[torch.from_numpy(out)] += torch.from_numpy(d)
    X = X.float()

    uv, z = project(X[None].expand(n, -1, -1), gt.cameras.extrinsics, gt.cameras.intrinsics)
    px = uv.round().long()
    inside = (px[..., 0] >= 0) & (px[..., 0] < w) & (px[..., 1] >= 0) & (px[..., 1] < h) & (z > 0)
    lin = px[..., 1].clamp(0, h - 1) * w + px[..., 0].clamp(0, w - 1)
    d_other = gt.depths.reshape(n, -1).gather(1, lin)
    visible = inside & (d_other > 0) & ((z - d_other).abs() < config.depth_tolerance * d_other)
    anchor_view = flat // (h * w)
    visible[anchor_view, torch.arange(m)] = True

    sim = umeyama(gt_pts[valid], prior.points[valid])
    Xp = apply_sim3(sim, X)
    obs_view, obs_point = visible.nonzero(as_tuple=True)
    obs_pixel = uv[obs_view, obs_point]
    obs_lin = obs_view * h * w + lin[obs_view, obs_point]
    acc = torch.zeros(n * h * w, 3).index_add_(0, obs_lin, Xp[obs_point])
    cnt = torch.zeros(n * h * w).index_add_(0, obs_lin, torch.ones(obs_lin.numel()))
    mask = cnt > 0
    acc[mask] /= cnt[mask, None]
    colors = views.images.reshape(-1, 3)[flat]
    cams = type(gt.cameras)(sim.transform_extrinsics(gt.cameras.extrinsics), gt.cameras.intrinsics, w, h)
    return SfMResult(cams, Xp, colors, obs_point, obs_view, obs_pixel, acc.reshape(n, h, w, 3), mask.reshape(n, h, w))


def _gradient_magnitude(gray: Tensor) -> Tensor:
    """(N, H, W) Sobel gradient magnitude of (N, H, W) images."""
    kx = torch.tensor([[-1.0, 0, 1], [-2, 0, 2], [-1, 0, 1]])
    k = torch.stack([kx, kx.T])[:, None]
    g = torch.nn.functional.conv2d(gray[:, None], k, padding=1)
    return g.norm(dim=1)


def _views_seeing(points: Tensor, gt: GroundTruth, tol: float = 0.01) -> Tensor:
    """(N, H, W) number of views whose ground-truth depth agrees with each pixel's point (itself included)."""
    n, h, w = gt.depths.shape
    flat = points.reshape(-1, 3)
    count = torch.zeros(n * h * w, dtype=torch.long)
    for j in range(n):
        uv, z = project(flat[None], gt.cameras.extrinsics[j:j + 1], gt.cameras.intrinsics[j:j + 1])
        px = uv[0].round().long()
        inside = (px[:, 0] >= 0) & (px[:, 0] < w) & (px[:, 1] >= 0) & (px[:, 1] < h) & (z[0] > 0)
        lin = px[:, 1].clamp(0, h - 1) * w + px[:, 0].clamp(0, w - 1)
        dj = gt.depths[j].reshape(-1)[lin]
        count += (inside & (dj > 0) & ((z[0] - dj).abs() < tol * dj)).long()
    return count.reshape(n, h, w)
