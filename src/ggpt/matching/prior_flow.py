"""Initial warps from the feed-forward prior: project view i's points X_d into view k."""

from __future__ import annotations

from torch import Tensor

from ggpt.geometry.camera import project
from ggpt.types import Prior


def prior_warps(prior: Prior, i: int, targets: list[int] | None = None) -> tuple[Tensor, Tensor]:
    """Project the prior point map of view i into the prior cameras ``targets`` (default: all).

    Args:
        prior: points (N, H, W, 3) and cameras at working resolution.
        i: the source view.
        targets: the T views k to project into.
    Returns:
        warp (T, H, W, 2): pixel (x, y) in view k of each pixel of view i (view i itself gives the
        identity up to the prior's own reprojection error); visible (T, H, W) bool: in front of
        camera k and inside its image (no occlusion test).
    """
    _, h, w, _ = prior.points.shape
    targets = list(range(prior.points.shape[0])) if targets is None else list(targets)
    n = len(targets)
    pts = prior.points[i].reshape(1, -1, 3).expand(n, -1, -1)
    pix, z = project(pts, prior.cameras.extrinsics[targets], prior.cameras.intrinsics[targets])
    pix, z = pix.reshape(n, h, w, 2), z.reshape(n, h, w)
    x, y = pix[..., 0], pix[..., 1]
    visible = (z > 0) & (x >= -0.5) & (x <= w - 0.5) & (y >= -0.5) & (y <= h - 0.5)
    return pix, visible
