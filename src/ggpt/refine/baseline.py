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
   noise.

σ and the outlier floors scale with the scene radius R = 3 std(X_s) (see ``patches.scene_std``), so
the refiner does not depend on the prior's unit.

Memory, beyond the inputs, for N views of H x W with L linked pixels: the output, 16 N H W bytes
(points and ``conf``; 12 more for mid-grey colours when none are given), 8 L for the alignment's
random draw (``align.sample_linked``), and one view at a time: its linked pixels, the KD-tree of at
most ``max_field_links`` links and the field on the coarse grid, about 250 H W bytes (50 MB at
518 x 388). At 100 views of 518 x 388 with half the pixels linked: 0.32 + 0.08 + 0.05 GB. (Before
the streaming rewrite the alignment copied the linked pixels, 32 L, and the similarity made 24 N H W
of temporaries.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from ggpt.geometry.align import apply_sim3
from ggpt.refine.align import align_prior_to_sfm, robust_umeyama, transform_maps
from ggpt.refine.patches import scene_std
from ggpt.refine.upsample import joint_bilateral_upsample
from ggpt.types import Prior, Reconstruction, SfMResult


@dataclass
class BaselineConfig:
    """Parameters of the classical refiner (no paper numbers: these are the baseline's own)."""

    trim_iters: int = 5  # Umeyama refits with inlier trimming
    trim_mad: float = 3.0  # inlier threshold in robust sigmas (1.4826 MAD)
    min_view_links: int = 100  # linked pixels a view needs for its own similarity
    per_view: bool = True  # step 2 on / off
    knn: int = 12  # links used per pixel by the residual field
    sigma_frac: float = 0.02  # σ of the field as a fraction of R = 3 std(X_s)
    # λ: weight of the zero residual ("keep the aligned prior"). A larger λ trusts a few links less: on
    # the dev split λ = 3 raised the mean AUC@5 (indoor-8 vggt 58.47 -> 59.76, pi3 67.43 -> 70.50,
    # object-8 40.24 -> 40.60), but on outdoor-8, whose priors are far off and whose links are sparse
    # in 3D against σ, it lost 1.6-8.6 on five of the six scenes measured (e.g. 42.2 -> 33.6): the
    # right λ depends on the prior's error and the links' density, so one fixed value stays small
    prior_weight: float = 0.05
    field: bool = True  # step 3 on / off
    query_stride: int = 2  # the field is evaluated every ``query_stride`` pixels, then upsampled (joint bilateral)
    max_field_links: int = 30_000  # links per view the field uses (a random subset beyond that, for speed)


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
    for i in range(n):
        m = mask[i]
        if int(m.sum()) < max(config.min_view_links, 3):
            continue
        if config.per_view:
            out[i] = apply_sim3(robust_umeyama(out[i][m], g[i][m], config.trim_iters, config.trim_mad, sigma), out[i])
        if config.field:
            st = config.query_stride
            coarse = out[i][::st, ::st]
            src, dst = out[i][m], g[i][m]
            if src.shape[0] > config.max_field_links:
                keep = torch.randperm(src.shape[0], generator=torch.Generator().manual_seed(i))[:config.max_field_links]
                src, dst = src[keep], dst[keep]
            delta, share = residual_field(coarse.reshape(-1, 3), src, dst - src, sigma, config)
            fields = torch.cat([delta, share[:, None]], dim=1).reshape(*coarse.shape[:2], 4)
            fine = joint_bilateral_upsample(fields, coarse, out[i], st, sigma)
            out[i] = out[i] + fine[..., :3]
            conf[i] = fine[..., 3]
    colors = torch.full((n, h, w, 3), 0.5) if colors is None else colors
    return Reconstruction(out, conf, sfm.cameras, colors, method="baseline")


def residual_field(query: Tensor, src: Tensor, res: Tensor, sigma: float,
                   config: BaselineConfig = BaselineConfig()) -> tuple[Tensor, Tensor]:
    """Kernel regression of link residuals at query points, after dropping inconsistent links.

    Args:
        query: (Q, 3) points where the field is wanted.
        src: (L, 3) positions of the links (aligned prior points of linked pixels).
        res: (L, 3) their residuals x_{d->s} - x_d.
        sigma: Gaussian bandwidth σ.
    Returns:
        (Q, 3) residuals Σ w r / (Σ w + λ) and (Q,) the share Σ w / (Σ w + λ).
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
    k = min(config.knn, len(src_np))
    if k == 0:
        return torch.zeros_like(query), torch.zeros(query.shape[0])
    tree = cKDTree(src_np)
    d, j = tree.query(query.double().numpy(), k=k, workers=-1)
    if k == 1:
        d, j = d[:, None], j[:, None]
    field, share = _kernel_mean(d, j, res_np, sigma, config.prior_weight)
    return torch.from_numpy(field).to(query), torch.from_numpy(share).float()


def _kernel_mean(d: np.ndarray, j: np.ndarray, res: np.ndarray, sigma: float, lam: float) -> tuple[np.ndarray, np.ndarray]:
    """Σ w r / (Σ w + λ) over neighbour lists (Q, k) of distances d and indices j."""
    wgt = np.exp(-0.5 * (d / sigma) ** 2)
    wsum = wgt.sum(1)
    field = np.einsum("qk,qkc->qc", wgt, res[j]) / (wsum + lam)[:, None]
    return field, wsum / (wsum + lam)
