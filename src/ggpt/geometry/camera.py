"""Pinhole projection and rigid transforms (OpenCV axes, world-to-camera, pixel centre at 0)."""

from __future__ import annotations

import torch
from torch import Tensor


def transform_points(T: Tensor, points: Tensor) -> Tensor:
    """Apply 4x4 transforms to points.

    Args:
        T: (..., 4, 4) transforms, broadcastable against the batch of ``points``.
        points: (..., P, 3).
    Returns:
        (..., P, 3) transformed points.
    """
    return points @ T[..., :3, :3].transpose(-1, -2) + T[..., None, :3, 3]


def invert_extrinsics(T: Tensor) -> Tensor:
    """(..., 4, 4) inverse of rigid transforms, computed in closed form."""
    R = T[..., :3, :3]
    t = T[..., :3, 3:]
    out = torch.zeros_like(T)
    out[..., :3, :3] = R.transpose(-1, -2)
    out[..., :3, 3:] = -R.transpose(-1, -2) @ t
    out[..., 3, 3] = 1.0
    return out


def world_to_camera(points: Tensor, extrinsics: Tensor) -> Tensor:
    """World points (N, P, 3) into the frames of N cameras with extrinsics (N, 4, 4)."""
    return transform_points(extrinsics, points)


def project(points: Tensor, extrinsics: Tensor, intrinsics: Tensor, eps: float = 1e-8) -> tuple[Tensor, Tensor]:
    """Project world points into N cameras.

    Args:
        points: (N, P, 3) world points (one set per camera).
        extrinsics: (N, 4, 4) world-to-camera.
        intrinsics: (N, 3, 3).
    Returns:
        pixels (N, P, 2) as (x, y), and depth (N, P) (z in the camera frame).
    """
    cam = world_to_camera(points, extrinsics)
    z = cam[..., 2]
    uv = cam @ intrinsics.transpose(-1, -2)
    safe = torch.where(z.abs() < eps, torch.full_like(z, eps), z)
    return uv[..., :2] / safe[..., None], z


def pixel_grid(height: int, width: int, device=None, dtype=torch.float32) -> Tensor:
    """(H, W, 2) pixel centres (x, y) with the top-left centre at (0, 0)."""
    ys, xs = torch.meshgrid(torch.arange(height, device=device, dtype=dtype),
                            torch.arange(width, device=device, dtype=dtype), indexing="ij")
    return torch.stack([xs, ys], dim=-1)


def unproject(pixels: Tensor, depth: Tensor, extrinsics: Tensor, intrinsics: Tensor) -> Tensor:
    """Lift pixels with z-depth into world points.

    Args:
        pixels: (N, P, 2) (x, y).
        depth: (N, P) z-depth.
        extrinsics: (N, 4, 4) world-to-camera.
        intrinsics: (N, 3, 3).
    Returns:
        (N, P, 3) world points.
    """
    ones = torch.ones_like(pixels[..., :1])
    rays = torch.cat([pixels, ones], dim=-1) @ torch.linalg.inv(intrinsics).transpose(-1, -2)
    cam = rays * depth[..., None]
    return transform_points(invert_extrinsics(extrinsics), cam)


def depth_to_world(depths: Tensor, extrinsics: Tensor, intrinsics: Tensor) -> Tensor:
    """(N, H, W) z-depth maps into (N, H, W, 3) world point maps."""
    n, h, w = depths.shape
    pix = pixel_grid(h, w, device=depths.device, dtype=depths.dtype).reshape(1, -1, 2).expand(n, -1, -1)
    return unproject(pix, depths.reshape(n, -1), extrinsics, intrinsics).reshape(n, h, w, 3)


def scale_intrinsics(K: Tensor, sx: float, sy: float) -> Tensor:
    """Intrinsics (..., 3, 3) for an image resized by (sx, sy), pixel centre at (0, 0).

    A pixel centre x maps to (x + 0.5) * sx - 0.5.
    """
    out = K.clone()
    out[..., 0, 0] = K[..., 0, 0] * sx
    out[..., 0, 1] = K[..., 0, 1] * sx
    out[..., 1, 1] = K[..., 1, 1] * sy
    out[..., 0, 2] = (K[..., 0, 2] + 0.5) * sx - 0.5
    out[..., 1, 2] = (K[..., 1, 2] + 0.5) * sy - 0.5
    return out


def relative_pose(extrinsics: Tensor) -> Tensor:
    """(N, N, 4, 4) relative poses: rel[i, j] maps camera-i coordinates to camera-j coordinates."""
    inv = invert_extrinsics(extrinsics)
    return extrinsics[None, :] @ inv[:, None]
