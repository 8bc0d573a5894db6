"""Small exact scenes for the refinement tests."""

import pytest
import torch

from ggpt.geometry.align import Sim3, apply_sim3
from ggpt.geometry.camera import depth_to_world
from ggpt.geometry.rotation import axis_angle_to_matrix
from ggpt.types import Cameras, GroundTruth, Prior, SfMResult


def toy_gt(n: int = 3, h: int = 24, w: int = 32) -> GroundTruth:
    """N cameras side by side looking down +z at a bumpy surface about 2 m away."""
    ext = torch.eye(4).repeat(n, 1, 1)
    ext[:, :3, :3] = axis_angle_to_matrix(torch.stack([torch.tensor([0.0, 0.1 * (i - 1), 0.0]) for i in range(n)]))
    ext[:, 0, 3] = torch.linspace(-0.3, 0.3, n)
    f = 0.9 * w
    K = torch.tensor([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1]]).repeat(n, 1, 1)
    ys, xs = torch.meshgrid(torch.linspace(-1, 1, h), torch.linspace(-1, 1, w), indexing="ij")
    depths = torch.stack([2.0 + 0.2 * torch.sin(3 * xs + i) * torch.cos(2 * ys) for i in range(n)])
    return GroundTruth(depths, Cameras(ext, K, w, h))


def full_sfm(gt: GroundTruth, points: torch.Tensor | None = None) -> SfMResult:
    """Every pixel linked to its exact ground-truth point (X_s = all GT points)."""
    pts = gt.points() if points is None else points
    n, h, w, _ = pts.shape
    flat = pts.reshape(-1, 3)
    m = flat.shape[0]
    view = torch.arange(m) // (h * w)
    pix = torch.stack([torch.arange(m) % w, (torch.arange(m) // w) % h], -1).float()
    return SfMResult(gt.cameras, flat.clone(), torch.full((m, 3), 0.5), torch.arange(m), view, pix, pts.clone(),
                     torch.ones(n, h, w, dtype=torch.bool))


def similarity_prior(gt: GroundTruth, view_scales: list[float]) -> Prior:
    """A prior that is a global similarity of the truth after scaling each view's depth by ``view_scales``."""
    pts = depth_to_world(gt.depths * torch.tensor(view_scales)[:, None, None], gt.cameras.extrinsics,
                         gt.cameras.intrinsics)
    sim = Sim3(0.5, axis_angle_to_matrix(torch.tensor([0.2, -0.4, 0.3])), torch.tensor([1.0, -2.0, 0.5]))
    return Prior(apply_sim3(sim, pts), torch.ones(pts.shape[:3]),
                 Cameras(sim.transform_extrinsics(gt.cameras.extrinsics), gt.cameras.intrinsics, gt.cameras.width,
                         gt.cameras.height))


@pytest.fixture
def toy():
    gt = toy_gt()
    return gt, similarity_prior(gt, [1.0, 1.05, 0.93]), full_sfm(gt)


@pytest.fixture(scope="session")
def make_gt():
    return toy_gt


@pytest.fixture(scope="session")
def make_sfm():
    return full_sfm


@pytest.fixture(scope="session")
def make_prior():
    return similarity_prior
