"""Exact dense matches of a box room, for the tests and benchmarks of the SfM stage.

Cameras stand inside an axis-aligned box and look at its walls. The inside of a box is convex,
so every wall point in a camera's frustum is visible: the warp T[i, k] is the projection of view
i's wall points into view k, exact, with zero cycle error wherever it lands in the image.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from ggpt.geometry.camera import pixel_grid, project, unproject
from ggpt.geometry.rotation import axis_angle_to_matrix
from ggpt.types import Cameras, Matches, Prior, Views

BOX_LO = (-2.0, -1.5, -1.0)
BOX_HI = (2.0, 1.5, 4.0)


@dataclass
class BoxRoom:
    """A synthetic scene with exact answers.

    Attributes:
        cameras: N ground-truth cameras.
        points: (N, H, W, 3) the wall point seen at every pixel.
        views: N images textured by a function of the wall point.
        matches: exact matches (plus ``noise_px`` Gaussian noise), certainty 1, cycle error 0 or inf.
    """

    cameras: Cameras
    points: Tensor
    views: Views
    matches: Matches

    def prior(self, cameras: Cameras | None = None, point_noise: float = 0.0) -> Prior:
        """A prior with the exact points (plus noise) and ``cameras`` (default the exact ones)."""
        pts = self.points + point_noise * torch.randn_like(self.points)
        conf = torch.ones(self.points.shape[:3])
        return Prior(pts, conf, cameras or self.cameras)


def box_cameras(n: int, width: int = 64, height: int = 48, focal: float | None = None, spread: float = 0.6,
                seed: int = 0) -> Cameras:
    """N cameras near the box centre, looking roughly down +z with a few degrees of rotation."""
    g = torch.Generator().manual_seed(seed)
    focal = focal or 0.8 * width
    centres = (torch.rand(n, 3, generator=g) - 0.5) * spread * torch.tensor([2.0, 1.0, 1.0])
    R = axis_angle_to_matrix((torch.rand(n, 3, generator=g) - 0.5) * torch.tensor([0.3, 0.5, 0.1]))
    ext = torch.eye(4).repeat(n, 1, 1)
    ext[:, :3, :3] = R
    ext[:, :3, 3] = -(R @ centres[..., None])[..., 0]
    K = torch.tensor([[focal, 0.0, (width - 1) / 2], [0.0, focal, (height - 1) / 2], [0.0, 0.0, 1.0]])
    return Cameras(ext, K.repeat(n, 1, 1), width, height)


def wall_points(cameras: Cameras) -> Tensor:
    """(N, H, W, 3) first intersection of every pixel ray with the box walls (from inside)."""
    n, h, w = len(cameras), cameras.height, cameras.width
    pix = pixel_grid(h, w).reshape(1, -1, 2).expand(n, -1, -1)
    far = unproject(pix, torch.ones(n, h * w), cameras.extrinsics, cameras.intrinsics)
    origin = cameras.centers[:, None, :]
    d = far - origin
    lo, hi = torch.tensor(BOX_LO), torch.tensor(BOX_HI)
    bound = torch.where(d > 0, hi, lo)
    t = ((bound - origin) / torch.where(d.abs() < 1e-12, torch.full_like(d, 1e-12), d)).amin(-1)
    return (origin + t[..., None] * d).reshape(n, h, w, 3)


def texture(points: Tensor) -> Tensor:
    """(..., 3) RGB in [0, 1]: 0.25 m cells of random colour (no repeating pattern a matcher could alias
    on) times smooth colour waves; the cell corners give Harris something to find."""
    cell = torch.floor(points / 0.25)
    seeds = torch.tensor([[12.9898, 78.233, 37.719], [39.346, 11.135, 83.155], [73.156, 52.235, 9.151]])
    colour = torch.frac(torch.sin(cell @ seeds.T) * 43758.5453).abs()  # a hash of the cell, per channel
    waves = 0.5 + 0.5 * torch.sin(points @ torch.tensor([[3.0, 1.0, 2.0], [1.0, 4.0, 1.5], [2.0, 1.0, 3.5]]))
    return (0.15 + 0.7 * colour) * (0.6 + 0.4 * waves)


def exact_matches(points: Tensor, cameras: Cameras, noise_px: float = 0.0, seed: int = 0) -> Matches:
    """Matches from known points: T[i, k] = projection of view i's points into view k."""
    n, h, w, _ = points.shape
    flat = points.reshape(1, n * h * w, 3).expand(n, -1, -1)
    uv, z = project(flat, cameras.extrinsics, cameras.intrinsics)  # (N_k, N_i*H*W, 2)
    warp = uv.reshape(n, n, h, w, 2).transpose(0, 1).contiguous()  # (i, k, H, W, 2)
    z = z.reshape(n, n, h, w).transpose(0, 1)
    x, y = warp[..., 0], warp[..., 1]
    inside = (z > 0) & (x >= -0.5) & (x <= w - 0.5) & (y >= -0.5) & (y <= h - 0.5)
    eye = torch.eye(n, dtype=torch.bool)[:, :, None, None]
    inside &= ~eye
    if noise_px > 0:
        g = torch.Generator().manual_seed(seed)
        warp = warp + noise_px * torch.randn(warp.shape, generator=g)
    cycle = torch.where(inside, torch.zeros_like(x), torch.full_like(x, torch.inf))
    return Matches.from_dense(warp, inside.float(), cycle)


def box_room(n: int = 4, width: int = 64, height: int = 48, noise_px: float = 0.0, seed: int = 0,
             spread: float = 0.6, cameras: Cameras | None = None) -> BoxRoom:
    """A box-room scene of ``n`` views at ``width`` x ``height`` with exact (or noisy) matches.

    ``cameras`` replaces the random ones (then ``n``, ``width``, ``height`` and ``spread`` are ignored).
    """
    cameras = cameras or box_cameras(n, width, height, spread=spread, seed=seed)
    n, width, height = len(cameras), cameras.width, cameras.height
    points = wall_points(cameras)
    views = Views(texture(points), [f"{i:06d}" for i in range(n)], [(width, height)] * n)
    return BoxRoom(cameras, points, views, exact_matches(points, cameras, noise_px, seed))


def perturb_cameras(cameras: Cameras, rot_deg: float = 1.0, trans: float = 0.05, seed: int = 1,
                    keep_first: bool = False) -> Cameras:
    """Cameras with every pose rotated by ``rot_deg`` about a random axis and moved by ``trans``."""
    g = torch.Generator().manual_seed(seed)
    n = len(cameras)
    axis = torch.randn(n, 3, generator=g)
    axis = axis / axis.norm(dim=1, keepdim=True)
    dir_ = torch.randn(n, 3, generator=g)
    dir_ = dir_ / dir_.norm(dim=1, keepdim=True)
    dR = axis_angle_to_matrix(axis * torch.deg2rad(torch.tensor(rot_deg)))
    ext = cameras.extrinsics.clone()
    ext[:, :3, :3] = dR @ ext[:, :3, :3]
    ext[:, :3, 3] = (dR @ ext[:, :3, 3:])[..., 0] + trans * dir_
    if keep_first:
        ext[0] = cameras.extrinsics[0]
    return Cameras(ext, cameras.intrinsics.clone(), cameras.width, cameras.height)
