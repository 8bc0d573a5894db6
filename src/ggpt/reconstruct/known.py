"""Putting a user's known cameras on a prior.

Known intrinsics replace the prior's (BA then keeps them fixed). Known poses move the prior's
points into the poses' frame by the similarity between the two sets of cameras, then replace its
cameras: the similarity is fitted (Umeyama) to the camera centres and to two points along each
camera's viewing and down axes, so it is determined for two views or centres on a line too.
"""

from __future__ import annotations

import logging

import torch
from torch import Tensor

from ggpt.geometry.align import Sim3, apply_sim3, umeyama
from ggpt.types import Cameras, Prior

log = logging.getLogger(__name__)


def camera_frame_points(cameras_ext: Tensor, length: Tensor | float) -> Tensor:
    """(3N, 3) world points: each camera's centre and the points ``length`` along its z and y axes.

    Args:
        cameras_ext: (N, 4, 4) world-to-camera.
        length: the axis length in world units.
    """
    R, t = cameras_ext[:, :3, :3].double(), cameras_ext[:, :3, 3].double()
    c = -(R.transpose(1, 2) @ t[..., None])[..., 0]
    z, y = R[:, 2], R[:, 1]  # rows of R are the camera axes in world coordinates
    return torch.cat([c, c + length * z, c + length * y])


def pose_similarity(prior_ext: Tensor, known_ext: Tensor, prior_depth: float) -> Sim3:
    """The similarity that takes the prior's world onto the known poses' world.

    Args:
        prior_ext, known_ext: (N, 4, 4) world-to-camera, the same views.
        prior_depth: a typical depth in the prior's units (the axis length there).
    """
    c_p = -(prior_ext[:, :3, :3].double().transpose(1, 2) @ prior_ext[:, :3, 3:].double())[..., 0]
    c_k = -(known_ext[:, :3, :3].double().transpose(1, 2) @ known_ext[:, :3, 3:].double())[..., 0]
    spread_p = float((c_p - c_p.mean(0)).norm(dim=-1).mean())
    spread_k = float((c_k - c_k.mean(0)).norm(dim=-1).mean())
    scale = spread_k / spread_p if spread_p > 1e-9 and spread_k > 1e-9 else 1.0
    src = camera_frame_points(prior_ext, prior_depth)
    dst = camera_frame_points(known_ext, prior_depth * scale)
    return umeyama(src, dst)


def apply_known_cameras(prior: Prior, intrinsics: Tensor | None = None, poses: Tensor | None = None) -> Prior:
    """The prior with known intrinsics (N, 3, 3) and/or known world-to-camera poses (N, 4, 4).

    Both at the prior's working size. Points follow the poses by one similarity, fitted on the views
    the prior placed; depth along each ray is the prior's. Known poses place every view.
    """
    if intrinsics is None and poses is None:
        return prior
    points, ext, registered = prior.points, prior.cameras.extrinsics, prior.registered
    K = intrinsics if intrinsics is not None else prior.cameras.intrinsics
    if poses is not None:
        placed = [i for i in range(len(prior)) if i not in set(prior.unregistered())] or list(range(len(prior)))
        R, t = ext[placed, None, None, :3, :3], ext[placed, None, None, :3, 3]
        depth = float(((R @ points[placed][..., None])[..., 0] + t)[..., 2].median())
        sim = pose_similarity(ext[placed], poses[placed], abs(depth))
        points = apply_sim3(Sim3(sim.scale, sim.R.float(), sim.t.float()), points)
        log.info("known poses: prior moved by a similarity of scale %.4g onto them", sim.scale)
        ext, registered = poses, None
    cams = Cameras(ext.float(), K.float(), prior.cameras.width, prior.cameras.height, source="known cameras")
    return Prior(points, prior.conf, cams, source=prior.source, registered=registered)
