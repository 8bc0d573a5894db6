"""Ground-truth correspondences between two views from depth and cameras (synthetic or real RGB-D)."""

from __future__ import annotations

import torch
from torch import Tensor

from ggpt.geometry.camera import pixel_grid, project, unproject
from ggpt.types import Cameras


def _camera(cam: Cameras | tuple[Tensor, Tensor]) -> tuple[Tensor, Tensor]:
    if isinstance(cam, Cameras):
        if len(cam) != 1:
            raise ValueError(f"gt_correspondences: expected a single camera, got {len(cam)}")
        return cam.extrinsics[0], cam.intrinsics[0]
    E, K = cam
    E, K = torch.as_tensor(E, dtype=torch.float32), torch.as_tensor(K, dtype=torch.float32)
    if E.shape != (4, 4) or K.shape != (3, 3):
        raise ValueError(f"gt_correspondences: expected (extrinsics (4, 4), intrinsics (3, 3)), got {tuple(E.shape)}, "
                         f"{tuple(K.shape)}")
    return E, K


def gt_correspondences(depth_i: Tensor, depth_k: Tensor, cam_i: Cameras | tuple[Tensor, Tensor],
                       cam_k: Cameras | tuple[Tensor, Tensor], rel_tol: float = 0.02,
                       abs_tol: float = 0.01) -> tuple[Tensor, Tensor]:
    """Where every pixel of view i lands in view k, and whether it is seen there.

    A pixel is co-visible when it has depth in i, projects in front of k and inside its image, and
    the depth of view k at one of the four pixels around the projection agrees with the projected
    depth within ``max(abs_tol, rel_tol * z)`` (the occlusion test).

    Args:
        depth_i: (H, W) z-depth of view i, 0 or non-finite = invalid.
        depth_k: (H', W') z-depth of view k.
        cam_i, cam_k: a one-camera ``Cameras`` or a pair (extrinsics (4, 4) world-to-camera, intrinsics (3, 3)).
        rel_tol, abs_tol: occlusion-test tolerance (relative to depth, and in depth units).
    Returns:
        pixels_in_k (H, W, 2) float (x, y) in view k (NaN where depth_i is invalid) and covisible (H, W) bool.
    """
    Ei, Ki = _camera(cam_i)
    Ek, Kk = _camera(cam_k)
    di = torch.as_tensor(depth_i, dtype=torch.float32)
    dk = torch.as_tensor(depth_k, dtype=torch.float32)
    dk = torch.where(torch.isfinite(dk) & (dk > 0), dk, torch.zeros_like(dk))
    h, w = di.shape
    hk, wk = dk.shape
    valid_i = torch.isfinite(di) & (di > 0)
    d = torch.where(valid_i, di, torch.ones_like(di))
    pix = pixel_grid(h, w).reshape(1, -1, 2)
    world = unproject(pix, d.reshape(1, -1), Ei[None], Ki[None])
    uv, z = project(world, Ek[None], Kk[None])
    uv, z = uv[0].reshape(h, w, 2), z[0].reshape(h, w)
    inside = (z > 0) & (uv[..., 0] > -0.5) & (uv[..., 0] < wk - 0.5) & (uv[..., 1] > -0.5) & (uv[..., 1] < hk - 0.5)
    x0 = uv[..., 0].floor().long()
    y0 = uv[..., 1].floor().long()
    tol = torch.clamp(rel_tol * z, min=abs_tol)
    agree = torch.zeros(h, w, dtype=torch.bool)
    for dx in (0, 1):
        for dy in (0, 1):
            xs = (x0 + dx).clamp(0, wk - 1)
            ys = (y0 + dy).clamp(0, hk - 1)
            dn = dk[ys, xs]
            agree |= (dn > 0) & ((dn - z).abs() <= tol)
    covisible = valid_i & inside & agree
    uv = torch.where(valid_i[..., None], uv, torch.full_like(uv, float("nan")))
    return uv, covisible


def covisibility(depths: Tensor, cameras: Cameras, stride: int = 1) -> Tensor:
    """(N, N) fraction of the valid pixels of view i that are co-visible in view k (diagonal 1).

    ``stride`` takes every stride-th pixel of the depth maps (intrinsics adjusted) for speed.
    """
    n = len(cameras)
    d = depths[:, ::stride, ::stride]
    K = cameras.intrinsics.clone()
    K[:, :2] /= stride  # pixel x of the subsampled map is x / stride exactly
    cams = Cameras(cameras.extrinsics, K, d.shape[2], d.shape[1])
    out = torch.eye(n)
    for i in range(n):
        valid = (d[i] > 0).sum().clamp_min(1)
        for k in range(n):
            if k != i:
                _, cov = gt_correspondences(d[i], d[k], cams.subset([i]), cams.subset([k]))
                out[i, k] = cov.sum() / valid
    return out


def is_connected(adjacency: Tensor) -> bool:
    """Whether an (N, N) boolean graph is connected (treated as undirected)."""
    a = adjacency | adjacency.T
    n = a.shape[0]
    seen = torch.zeros(n, dtype=torch.bool)
    seen[0] = True
    frontier = seen.clone()
    while frontier.any():
        new = a[frontier].any(0) & ~seen
        seen |= new
        frontier = new
    return bool(seen.all())
