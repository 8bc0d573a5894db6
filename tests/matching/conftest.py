"""Shared helpers of the matching tests: a deterministic multi-scale texture."""

import cv2
import numpy as np
import pytest


def make_texture(height: int, width: int, seed: int = 0) -> np.ndarray:
    """(H, W, 3) float32 gray texture in [0, 1]: noise summed over scales 1, 2, 4, 8."""
    rng = np.random.default_rng(seed)
    img = np.zeros((height, width), np.float32)
    for s in (1, 2, 4, 8):
        noise = rng.random((height // s + 2, width // s + 2)).astype(np.float32)
        img += cv2.resize(noise, (width + 2 * s, height + 2 * s), interpolation=cv2.INTER_CUBIC)[:height, :width] / s**0.5
    img = (img - img.min()) / (img.max() - img.min())
    return np.repeat(img[..., None], 3, axis=-1)


@pytest.fixture
def texture():
    return make_texture


def plane_scene(n_views: int = 3, step: int = 12, height: int = 64, width: int = 96, prior_offset: float = 0.08):
    """A fronto-parallel textured plane at z = 1 seen by cameras translated along x.

    View j is the crop of one texture starting at column ``step * j``, so pixel u of view j is at
    u + step * (j - k) in view k (exactly). The prior's point maps are the true ones moved by
    ``prior_offset`` along x (100 * prior_offset px of flow error).

    Returns:
        views, prior, gt (ggpt.types), and the true shift matrix (N, N) of x.
    """
    import torch

    from ggpt.geometry.camera import depth_to_world
    from ggpt.types import Cameras, GroundTruth, Prior, Views

    f = 100.0
    tex = make_texture(height, width + step * (n_views - 1), seed=3)
    images = torch.from_numpy(np.stack([tex[:, step * j: step * j + width] for j in range(n_views)]))
    K = torch.tensor([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1]]).expand(n_views, 3, 3).clone()
    E = torch.eye(4).repeat(n_views, 1, 1)
    E[:, 0, 3] = -torch.arange(n_views, dtype=torch.float32) * step / f  # centre at x = step * j / f
    cams = Cameras(E, K, width, height)
    depths = torch.ones(n_views, height, width)
    points = depth_to_world(depths, E, K) + torch.tensor([prior_offset, 0.0, 0.0])
    views = Views(images, [f"{j:06d}" for j in range(n_views)], [(width, height)] * n_views)
    shift = step * (torch.arange(n_views)[:, None] - torch.arange(n_views)[None, :]).float()
    return views, Prior(points, torch.ones(n_views, height, width), cams), GroundTruth(depths, cams), shift


@pytest.fixture
def plane():
    return plane_scene
