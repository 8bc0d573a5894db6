"""A classical, learning-free refiner: align the prior to X_s, then spread the residuals of the links.

Three steps, each vectorised over pixels (Python loops only over views and a few iterations):

1. Global similarity X_d -> X_s: Umeyama on linked pixels (x_d, x_{d->s}), iterated with inlier
   trimming (residuals above ``trim_mad`` robust sigmas, MAD-based, are dropped).
2. Per-view similarity: each view with at least ``min_view_links`` linked pixels gets its own trimmed
   Umeyama of its (globally aligned) point map onto its guidance; this removes most of a
   feed-forward prior's multi-view inconsistency (per-view scale, pose and depth-shift errors).
3. Residual field: the remaining residuals r = x_{d->s} - x_d of each view's inlier links are spread
   to every pixel of that view by Gaussian kernel regression in 3D over the k nearest links
   (scipy cKDTree on the aligned prior points), r(x) = Σ w_j r_j / (Σ w_j + λ) with
   w_j = exp(-|x - x_j|^2 / 2σ^2). 3D distances keep residuals from leaking across depth
   discontinuities; λ is the weight of the "no correction" hypothesis, so pixels far (several σ)
   from any link keep their aligned prior. Links whose residual disagrees with the leave-one-out
   field of their neighbours by more than ``trim_mad`` robust sigmas are dropped first (outliers of
   X_s). Linked pixels get the smoothed field too, not their raw guidance: it averages the guidance
   noise. With ``precision`` (off by default: see ``BaselineConfig``) the links are weighed by how well X_s is triangulated
   there against how good the prior is (``ErrorModel``): a link's variance grows as 1 / sin^2 of its
   rays' angle, the links' mean is precision-weighted and the share is scaled by p / (p + p_prior).
   Narrow-angle links (far or seen by near views only) are often worse than a good prior
   (docs/decisions.md#baseline-narrow-angle-links).

σ and the outlier floors scale with the scene radius R = 3 std(X_s) (see ``patches.scene_std``), so
the refiner does not depend on the prior's unit.

Memory, beyond the inputs, for N views of H x W with L linked pixels: the output, 16 N H W bytes
(points and ``conf``; 12 more for mid-grey colours when none are given), 8 L for the alignment's
random draw (``align.sample_linked``), and one view at a time: its linked pixels, the KD-tree of at
most ``max_field_links`` links and the field on the coarse grid, about 250 H W bytes (50 MB at
518 x 388). The error model adds 4 N H W bytes (its per-pixel q; 16 more for the float64 sums
while it is built) and a 200k-link sample. At 100 views of 518 x 388 with half the pixels
linked: 0.32 + 0.08 + 0.05 GB, and 0.08 GB for the model (0.4 GB while it is built;
docs/decisions.md#baseline-memory).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from ggpt.geometry.align import apply_sim3
from ggpt.geometry.camera import project
from ggpt.refine.align import align_prior_to_sfm, robust_umeyama, transform_maps
from ggpt.refine.patches import scene_std
from ggpt.refine.upsample import joint_bilateral_upsample
from ggpt.types import Cameras, Prior, Reconstruction, SfMResult


@dataclass
class BaselineConfig:
    """Parameters of the classical refiner (no paper numbers: these are the baseline's own)."""

    trim_iters: int = 5  # Umeyama refits with inlier trimming
    trim_mad: float = 3.0  # inlier threshold in robust sigmas (1.4826 MAD)
    min_view_links: int = 100  # linked pixels a view needs for its own similarity
    per_view: bool = True  # step 2 on / off
    knn: int = 12  # links used per pixel by the residual field
    sigma_frac: float = 0.02  # σ of the field as a fraction of R = 3 std(X_s)
    # λ: weight of the zero residual ("keep the aligned prior"); small, since the best λ depends on the
    # prior's error and the links' density (docs/decisions.md#baseline-prior-weight)
    prior_weight: float = 0.05
    field: bool = True  # step 3 on / off
    query_stride: int = 2  # the field is evaluated every ``query_stride`` pixels, then upsampled (joint bilateral)
    max_field_links: int = 30_000  # links per view the field uses (a random subset beyond that, for speed)
    # weigh the links by X_s's triangulation precision against the prior's (``ErrorModel``); off: it loses
    # outdoors, where the prior's error dwarfs X_s's (docs/decisions.md#baseline-precision-weighting)
    precision: bool = False
    # alpha <= (cap x the median reprojection error)^2 (``error_model``); the cap bounds the worst
    # outdoor scene's loss (docs/decisions.md#baseline-precision-cap)
    precision_cap: float = 0.75


def refine_baseline(prior: Prior, sfm: SfMResult, config: BaselineConfig = BaselineConfig(),
                    colors: Tensor | None = None) -> Reconstruction:
    """Refine a prior with an SfM result, classically (see the module docstring).

    Args:
        prior: dense point maps X_d (N, H, W, 3).
        sfm: X_s, its guidance map (N, H, W, 3) and mask, and the refined cameras.
        colors: (N, H, W, 3) RGB for the output, mid-grey if None.
    Returns:
        a Reconstruction in X_s's frame with the SfM cameras; ``conf`` is the share of the field's
        weight that came from links, in [0, 1] (0 where the aligned prior was kept).
    """
    n, h, w, _ = prior.points.shape
    mask, g = sfm.guidance_mask, sfm.guidance
    sigma = config.sigma_frac * 3.0 * scene_std(sfm.points)
    out = transform_maps(align_prior_to_sfm(prior.points, sfm, config.trim_iters, config.trim_mad, sigma), prior.points)
    conf = torch.zeros(n, h, w)
    ok = [int(mask[i].sum()) >= max(config.min_view_links, 3) for i in range(n)]
    for i in range(n):
        if ok[i] and config.per_view:
            m = mask[i]
            out[i] = apply_sim3(robust_umeyama(out[i][m], g[i][m], config.trim_iters, config.trim_mad, sigma), out[i])
    model = error_model(out, sfm, config.precision_cap) if config.precision and config.field else None
    for i in range(n):
        m = mask[i]
        if not ok[i]:
            continue
        if config.field:
            st = config.query_stride
            coarse = out[i][::st, ::st]
            src, dst = out[i][m], g[i][m]
            query = coarse.reshape(-1, 3)
            var = var_prior = None
            if model is not None:
                var, var_prior = model.link_variance(i, out[i], m), model.prior_variance(i, query)
            if src.shape[0] > config.max_field_links:
                keep = torch.randperm(src.shape[0], generator=torch.Generator().manual_seed(i))[:config.max_field_links]
                src, dst = src[keep], dst[keep]
                var = var[keep] if var is not None else None
            delta, share = residual_field(query, src, dst - src, sigma, config, var, var_prior)
            fields = torch.cat([delta, share[:, None]], dim=1).reshape(*coarse.shape[:2], 4)
            fine = joint_bilateral_upsample(fields, coarse, out[i], st, sigma)
            out[i] = out[i] + fine[..., :3]
            conf[i] = fine[..., 3]
    colors = torch.full((n, h, w, 3), 0.5) if colors is None else colors
    return Reconstruction(out, conf, sfm.cameras, colors, method="baseline")


def residual_field(query: Tensor, src: Tensor, res: Tensor, sigma: float,
                   config: BaselineConfig = BaselineConfig(), var: Tensor | None = None,
                   var_prior: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """Kernel regression of link residuals at query points, after dropping inconsistent links.

    Args:
        query: (Q, 3) points where the field is wanted.
        src: (L, 3) positions of the links (aligned prior points of linked pixels).
        res: (L, 3) their residuals x_{d->s} - x_d.
        sigma: Gaussian bandwidth σ.
        var, var_prior: (L,) the links' error variance and (Q,) the prior's at the queries (same units,
            ``ErrorModel``), or None: links exact.
    Returns:
        (Q, 3) residuals Σ w r / (Σ w + λ) and (Q,) the share Σ w / (Σ w + λ); with variances, the
        links' mean is weighted by their precisions p = 1 / var, and the share is scaled by
        p̄ / (p̄ + 1 / var_prior), p̄ the kernel-weighted mean precision of the query's links.
    """
    from scipy.spatial import cKDTree

    src_np = src.double().numpy()
    res_np = res.double().numpy()
    k = min(config.knn + 1, len(src_np))
    if k >= 2:
        tree = cKDTree(src_np)
        d, j = tree.query(src_np, k=k, workers=-1)
        loo = _kernel_mean(d[:, 1:], j[:, 1:], res_np, sigma, config.prior_weight)[0]
        err = np.linalg.norm(res_np - loo, axis=1)
        thr = max(float(np.median(err) + config.trim_mad * 1.4826 * np.median(np.abs(err - np.median(err)))), sigma)
        keep = err <= thr
        src_np, res_np = src_np[keep], res_np[keep]
        if var is not None:
            var = var[torch.from_numpy(keep)]
    k = min(config.knn, len(src_np))
    if k == 0:
        return torch.zeros_like(query), torch.zeros(query.shape[0])
    tree = cKDTree(src_np)
    d, j = tree.query(query.double().numpy(), k=k, workers=-1)
    if k == 1:
        d, j = d[:, None], j[:, None]
    if var is None:
        field, share = _kernel_mean(d, j, res_np, sigma, config.prior_weight)
    else:  # the kernel weights once, for the share and the precision-weighted mean
        prec = 1.0 / np.maximum(var.double().numpy(), 1e-300)
        wgt = np.exp(-0.5 * (d / sigma) ** 2)
        wsum = wgt.sum(1)
        wp = wgt * prec[j]
        mean = np.einsum("qk,qkc->qc", wp, res_np[j]) / np.maximum(wp.sum(1), 1e-300)[:, None]
        pbar = wp.sum(1) / np.maximum(wsum, 1e-300)
        vp = var_prior.double().numpy()
        share = wsum / (wsum + config.prior_weight) * np.where(vp > 0, pbar * vp / (pbar * vp + 1.0), 0.0)
        field = mean * share[:, None]
    return torch.from_numpy(field).to(query), torch.from_numpy(share).float()


def _kernel_mean(d: np.ndarray, j: np.ndarray, res: np.ndarray, sigma: float, lam: float) -> tuple[np.ndarray, np.ndarray]:
    """Σ w r / (Σ w + λ) over neighbour lists (Q, k) of distances d and indices j."""
    wgt = np.exp(-0.5 * (d / sigma) ** 2)
    wsum = wgt.sum(1)
    field = np.einsum("qk,qkc->qc", wgt, res[j]) / (wsum + lam)[:, None]
    return field, wsum / (wsum + lam)


@dataclass
class ErrorModel:
    """How far X_s's links and the aligned prior are from the truth, relative to the depth (per axis).

    A link's variance is ``alpha (q z)^2``: q = 1 / (f sin theta) for the focal f of its view and the
    largest ray angle theta of its point is a triangulated depth's relative error per pixel of image
    error, so X_s is only as good as its rays are wide. The aligned prior's is ``beta z^2``. Both are
    fitted to the links' disagreements (``fit_error_model``).
    """

    q: Tensor  # (N, H, W) per linked pixel (``link_uncertainty``)
    alpha: float
    beta: float
    cameras: Cameras

    def link_variance(self, i: int, points: Tensor, mask: Tensor) -> Tensor:
        """(L,) variance of view i's links (``mask``) at their aligned prior ``points`` (H, W, 3)."""
        z = view_depth(self.cameras, i, points[mask]).double()
        return (self.alpha * (self.q[i][mask].double() * z) ** 2).float()

    def prior_variance(self, i: int, points: Tensor) -> Tensor:
        """(Q,) variance of the aligned prior at (Q, 3) points of view i."""
        return (self.beta * view_depth(self.cameras, i, points).double() ** 2).float()


def error_model(aligned: Tensor, sfm: SfMResult, cap: float = 0.0, max_links: int = 200_000) -> ErrorModel | None:
    """``ErrorModel`` of the similarity-aligned prior (N, H, W, 3) and X_s, fitted on at most ``max_links``.

    ``cap`` > 0 bounds alpha by (cap x X_s's median reprojection error)^2: where the prior's error is
    much larger than X_s's everywhere, the disagreements are the prior's alone and do not say how
    X_s's grows with q. Returns None where the links do not disagree with the prior at all: nothing
    then tells the two apart, and the links count as exact.
    """
    mask = sfm.guidance_mask
    q = link_uncertainty(sfm)
    total = int(mask.sum())
    gen = torch.Generator().manual_seed(0)
    res, qs = [], []
    for i in range(len(aligned)):
        m = mask[i]
        k = int(m.sum())
        if not k:
            continue
        take = torch.randperm(k, generator=gen)[:max(1, round(max_links * k / total))]
        x, gi = aligned[i][m][take], sfm.guidance[i][m][take]
        z = view_depth(sfm.cameras, i, x).clamp_min(1e-12)
        res.append((gi - x) / z[:, None])
        qs.append(q[i][m][take])
    beta, alpha = fit_error_model(torch.cat(res), torch.cat(qs), max_links=max_links)
    if not beta > 0:
        return None
    if cap > 0:
        alpha = min(alpha, (cap * reprojection_error(sfm)) ** 2)
    return ErrorModel(q, alpha, beta, sfm.cameras)


def reprojection_error(sfm: SfMResult, max_obs: int = 1_000_000) -> float:
    """Median reprojection error (px) of X_s's observations (of ``max_obs`` evenly spaced ones beyond that)."""
    step = max(1, len(sfm.obs_point) // max_obs)
    point, view, pixel = sfm.obs_point[::step], sfm.obs_view[::step], sfm.obs_pixel[::step]
    cams = sfm.cameras
    uv, _ = project(sfm.points[point][:, None], cams.extrinsics.to(sfm.points)[view],
                    cams.intrinsics.to(sfm.points)[view])
    return float((uv[:, 0] - pixel.to(uv)).norm(dim=-1).median())


def link_uncertainty(sfm: SfMResult) -> Tensor:
    """(N, H, W): per linked pixel, q = 1 / (f sin theta), a triangulated depth's relative error per pixel.

    f is the linked view's focal and theta the point's largest ray angle, taken as twice the largest
    angle of one of its rays to their mean (exact for two rays); averaged as a variance over the points
    linked to a pixel, as ``guidance_maps`` averages the points; zero where unlinked. Observations go
    in blocks of points (``guidance._blocks``): 16 N H W bytes of float64 sums besides a block.
    """
    from ggpt.sfm.guidance import _blocks, _is_sorted

    cams = sfm.cameras
    n, h, w = sfm.guidance_mask.shape
    pts, obs_point, obs_view = sfm.points, sfm.obs_point, sfm.obs_view
    if not _is_sorted(obs_point):
        order = torch.argsort(obs_point)
        obs_point, obs_view = obs_point[order], obs_view[order]
    centre = cams.centers.to(pts)
    focal = cams.intrinsics.to(pts)[:, 0, 0]
    total = torch.zeros(n * h * w + 1, dtype=torch.float64)
    count = torch.zeros(n * h * w + 1, dtype=torch.float64)
    for lo, hi, px, inside in _blocks(pts, obs_point, obs_view, cams):
        point, view = obs_point[lo:hi], obs_view[lo:hi]
        first = int(point[0])
        local = point - first
        rays = torch.nn.functional.normalize(pts[point] - centre[view], dim=-1)
        mean = torch.zeros(int(local[-1]) + 1, 3, dtype=pts.dtype).index_add_(0, local, rays)
        mean = torch.nn.functional.normalize(mean, dim=-1)
        half = torch.arccos((rays * mean[local]).sum(-1).clamp(-1, 1))
        theta = torch.zeros(len(mean), dtype=pts.dtype).scatter_reduce(0, local, half, "amax") * 2
        q2 = (1.0 / (focal[view] * torch.sin(theta[local]).clamp_min(1e-3))).double() ** 2
        flat = torch.where(inside, (view * h + px[:, 1]) * w + px[:, 0], n * h * w)
        total.index_add_(0, flat, q2)
        count.index_add_(0, flat, torch.ones_like(q2))
    return (total[:-1] / count[:-1].clamp_min(1)).sqrt().reshape(n, h, w).float()


def view_depth(cameras: Cameras, i: int, points: Tensor) -> Tensor:
    """Depth of (..., 3) points in view i's camera."""
    ext = cameras.extrinsics[i].to(points)
    return points @ ext[2, :3] + ext[2, 3]


RESOLUTION = 1e-6  # relative disagreement (per axis) below which X_s and the prior agree: float32 rounding


def fit_error_model(res: Tensor, q: Tensor, bins: int = 10, max_links: int = 200_000) -> tuple[float, float]:
    """(beta, alpha) of E |r|^2 / 3 = beta + alpha q^2 over the links' relative disagreements r (L, 3), q (L,).

    Links are binned by q (quantiles); a bin's per-axis variance is its median |r|^2 over the
    chi-square(3) median (robust to X_s's outliers), and a non-negative least-squares line through the
    bins, in relative terms (every bin counts alike), gives both. Where the line's intercept is zero
    the prior's error is below what the bins resolve, and beta is its bound, the variance of the
    best-triangulated bin (the disagreement there is the prior's error and X_s's together; zero where
    that is under ``RESOLUTION``, float32 rounding, and nothing tells the two apart): the prior
    then counts as better than X_s's best links, not as worthless
    (docs/decisions.md#baseline-error-model-floor).
    """
    from scipy.optimize import nnls

    if res.shape[0] > max_links:
        keep = torch.randperm(res.shape[0], generator=torch.Generator().manual_seed(0))[:max_links]
        res, q = res[keep], q[keep]
    r2 = (res.double() ** 2).sum(-1).numpy()
    qq = q.double().numpy() ** 2
    groups = [g for g in np.array_split(np.argsort(qq), bins) if len(g)]
    v = np.array([np.median(r2[g]) / 2.366 for g in groups])
    x = np.array([np.median(qq[g]) for g in groups])
    scale = 1.0 / np.maximum(v, 1e-300)
    (beta, alpha), _ = nnls(np.stack([np.ones_like(x), x], 1) * scale[:, None], v * scale)
    if not beta > 0 and v[0] > RESOLUTION**2:
        beta = float(v[0])
    return float(beta), float(alpha)
