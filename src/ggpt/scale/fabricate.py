"""Fabricated N-view inputs for memory measurements of the refiners and the guidance maps.

A real scene's prior and an SfM result for it (``refine.synthetic_sfm``, ground truth with noise, or
any SfMResult) are repeated to N views: copy c of view i (view c * n0 + i) is the same view moved by
c times an offset along the scene's x axis, about 1.1 times the scene's extent, so the copies do not
overlap and the cloud grows with N the way a walk-through does (constant density, growing extent).
Only for measurements: the copies are exact translations, nothing a real sequence looks like
in detail.
"""

from __future__ import annotations

import torch
from torch import Tensor

from ggpt.types import Cameras, Prior, SfMResult


def _shifted_extrinsics(ext: Tensor, offset: Tensor) -> Tensor:
    """World-to-camera (V, 4, 4) of cameras moved by ``offset`` (3,) in the world: E @ T(-offset)."""
    out = ext.clone()
    out[:, :3, 3] = ext[:, :3, 3] - ext[:, :3, :3] @ offset
    return out


def repeat_views(prior: Prior, sfm: SfMResult, n: int) -> tuple[Prior, SfMResult]:
    """The prior and the SfM result repeated (translated copies) to ``n`` views (see the module docstring).

    Args:
        prior: n0 views (N0, H, W, 3); sfm: its SfM result in the same frame.
        n: the number of views wanted; the last copy is cut at n.
    Returns:
        the prior and the SfM result of n views; X_s holds the points observed in the kept views.
    """
    n0 = len(prior)
    pts = sfm.points
    extent = float((pts.max(0).values - pts.min(0).values)[0]) if len(pts) else 1.0
    step = torch.tensor([1.1 * max(extent, 1e-6), 0.0, 0.0])
    copies = -(-n // n0)
    P, C, E, K, SE, SK = [], [], [], [], [], []
    X, col, op, ov, opx, G, M = [], [], [], [], [], [], []
    base = 0
    for c in range(copies):
        keep = min(n0, n - c * n0)
        off = step * c
        P.append(prior.points[:keep] + off)
        C.append(prior.conf[:keep])
        E.append(_shifted_extrinsics(prior.cameras.extrinsics[:keep], off))
        K.append(prior.cameras.intrinsics[:keep])
        SE.append(_shifted_extrinsics(sfm.cameras.extrinsics[:keep], off))
        SK.append(sfm.cameras.intrinsics[:keep])
        obs = sfm.obs_view < keep
        used = torch.zeros(len(pts), dtype=torch.bool)
        used[sfm.obs_point[obs]] = True
        remap = torch.cumsum(used.long(), 0) - 1
        X.append(pts[used] + off)
        col.append(sfm.colors[used])
        op.append(remap[sfm.obs_point[obs]] + base)
        ov.append(sfm.obs_view[obs] + c * n0)
        opx.append(sfm.obs_pixel[obs])
        base += int(used.sum())
        m = sfm.guidance_mask[:keep]
        G.append(torch.where(m[..., None], sfm.guidance[:keep] + off, 0.0))
        M.append(m)
    h, w = prior.cameras.height, prior.cameras.width
    op_all, ov_all, opx_all = torch.cat(op), torch.cat(ov), torch.cat(opx)
    order = torch.argsort(op_all, stable=True)  # observations sorted by point, as run_sfm returns them
    out_prior = Prior(torch.cat(P), torch.cat(C), Cameras(torch.cat(E), torch.cat(K), w, h))
    out_sfm = SfMResult(Cameras(torch.cat(SE), torch.cat(SK), w, h), torch.cat(X), torch.cat(col), op_all[order],
                        ov_all[order], opx_all[order], torch.cat(G), torch.cat(M))
    return out_prior, out_sfm
