"""BA anchor selection: the n_BA most salient pixels per view whose track is seen in >= 2 views.

The paper ranks pixels by SuperPoint saliency; no weights can be downloaded here, so the
default is a weights-free corner response (Harris or Shi-Tomasi, through OpenCV). Backends are
chosen by name from ``SALIENCY``; ``superpoint`` is an optional adapter.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

SaliencyFn = Callable[[Tensor], Tensor]
SALIENCY: dict[str, SaliencyFn] = {}


def register_saliency(name: str) -> Callable[[SaliencyFn], SaliencyFn]:
    """Decorator: make ``fn(gray (N, H, W) in [0, 1]) -> (N, H, W) score`` available as ``name``."""

    def wrap(fn: SaliencyFn) -> SaliencyFn:
        SALIENCY[name] = fn
        return fn

    return wrap


def saliency(gray: Tensor, name: str = "harris") -> Tensor:
    """(N, H, W) saliency of (N, H, W) gray images by the backend ``name``."""
    if name not in SALIENCY:
        raise KeyError(f"unknown saliency backend {name!r}; available: {sorted(SALIENCY)}")
    return SALIENCY[name](gray)


def _opencv_response(gray: Tensor, fn: Callable[[np.ndarray], np.ndarray]) -> Tensor:
    import cv2  # noqa: F401  (imported here so that a missing OpenCV fails with the backend's name)

    imgs = gray.detach().float().cpu().numpy()
    return torch.from_numpy(np.stack([fn(np.ascontiguousarray(g)) for g in imgs])).to(gray.device)


@register_saliency("harris")
def harris_saliency(gray: Tensor) -> Tensor:
    """Harris corner response (block 3, Sobel 3, k = 0.04)."""
    import cv2

    return _opencv_response(gray, lambda g: cv2.cornerHarris(g, 3, 3, 0.04))


@register_saliency("shi_tomasi")
def shi_tomasi_saliency(gray: Tensor) -> Tensor:
    """Shi-Tomasi response: the smaller eigenvalue of the structure tensor (block 3, Sobel 3)."""
    import cv2

    return _opencv_response(gray, lambda g: cv2.cornerMinEigenVal(g, 3, 3))


@register_saliency("superpoint")
def superpoint_saliency(gray: Tensor) -> Tensor:
    """SuperPoint keypoint scores splatted into a dense map (needs the ``lightglue`` package)."""
    try:
        from lightglue import SuperPoint
    except ImportError as exc:
        raise ImportError("saliency backend 'superpoint' needs the lightglue package "
                          "(pip install git+https://github.com/cvg/LightGlue); "
                          "the weights-free 'harris' and 'shi_tomasi' backends need nothing") from exc
    model = SuperPoint(max_num_keypoints=None).eval()
    n, h, w = gray.shape
    out = torch.zeros(n, h, w)
    with torch.no_grad():
        for i in range(n):
            feats = model({"image": gray[i][None, None].float()})
            kp = feats["keypoints"][0].round().long()
            kp[:, 0].clamp_(0, w - 1)
            kp[:, 1].clamp_(0, h - 1)
            out[i, kp[:, 1], kp[:, 0]] = feats["keypoint_scores"][0].float()
    return out


@dataclass
class AnchorConfig:
    """How BA anchors are chosen."""

    per_view: int = 2048  # n_BA
    saliency: str = "harris"  # SuperPoint in the paper; weights-free by default here
    nms_radius: int = 2  # pixels; a local maximum in a (2r+1)^2 window is preferred


def select_anchors(score: Tensor, eligible: Tensor, config: AnchorConfig = AnchorConfig()) -> tuple[Tensor, Tensor]:
    """Greedy per-view choice of the most salient eligible pixels, local maxima first.

    A pixel is eligible when its track is seen in the anchor view and >= 1 other view under
    M_BA. Among eligible pixels, those that are the maximum of their (2r+1)^2 neighbourhood come
    first (by score), then the rest (by score), so a view with few corners still gets n_BA
    anchors when it has that many eligible pixels.

    Args:
        score: (N, H, W) saliency.
        eligible: (N, H, W) bool.
    Returns:
        anchor_view (M,) long and anchor_pixel (M, 2) long (u, v), M <= N * per_view.
    """
    n, h, w = score.shape
    s = torch.where(eligible, score.double(), torch.full_like(score, -torch.inf, dtype=torch.float64))
    r = config.nms_radius
    local_max = (s == F.max_pool2d(s[:, None], 2 * r + 1, stride=1, padding=r)[:, 0]) & eligible
    # rank: local maxima above every other eligible pixel, each group by saliency
    lo = torch.where(eligible, s, torch.inf).amin((1, 2), keepdim=True)
    hi = torch.where(eligible, s, -torch.inf).amax((1, 2), keepdim=True)
    rank = (s - lo) + local_max * (hi - lo + 1.0)
    rank = torch.where(eligible, rank, -1.0).reshape(n, -1)
    k = min(config.per_view, h * w)
    top_rank, top_idx = rank.topk(k, dim=1)
    keep = top_rank >= 0
    views = torch.arange(n, device=score.device)[:, None].expand(n, k)[keep]
    idx = top_idx[keep]
    return views, torch.stack([idx % w, idx // w], dim=1)



def held_out_pixels(eligible: Tensor, anchor_view: Tensor, anchor_pixel: Tensor, per_view: int,
                    seed: int = 0) -> tuple[Tensor, Tensor]:
    """A random sample of eligible pixels that are not anchors: tracks BA never sees, to judge it by.

    Args:
        eligible: (N, H, W) bool; anchor_view (M,), anchor_pixel (M, 2) the BA anchors.
        per_view: pixels drawn per view (fewer where fewer are left).
    Returns:
        view (K,) long and pixel (K, 2) long (u, v).
    """
    n, h, w = eligible.shape
    free = eligible.clone()
    free[anchor_view, anchor_pixel[:, 1], anchor_pixel[:, 0]] = False
    g = torch.Generator().manual_seed(seed)
    views, pixels = [], []
    for i in range(n):
        idx = torch.nonzero(free[i].reshape(-1), as_tuple=True)[0]
        pick = idx[torch.randperm(len(idx), generator=g)[:per_view]]
        views.append(torch.full((len(pick),), i, dtype=torch.long))
        pixels.append(torch.stack([pick % w, pick // w], dim=1))
    return torch.cat(views), torch.cat(pixels)
