"""A tiny training data folder: two 2-view windows at the working size with a synthetic X_s."""

import pytest
import torch

from ggpt.geometry.align import Sim3, apply_sim3
from ggpt.geometry.rotation import axis_angle_to_matrix
from ggpt.types import Cameras, GroundTruth, Prior, Scene, Views

W, H = 518, 388


def bumpy_gt(n: int = 2, seed: int = 0) -> GroundTruth:
    """N cameras side by side looking down +z at a bumpy wall about 2 m away (W x H)."""
    ext = torch.eye(4).repeat(n, 1, 1)
    ext[:, :3, :3] = axis_angle_to_matrix(torch.stack([torch.tensor([0.0, 0.08 * (i - 0.5), 0.0]) for i in range(n)]))
    ext[:, 0, 3] = torch.linspace(-0.2, 0.2, n)
    f = 0.9 * W
    K = torch.tensor([[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1]]).repeat(n, 1, 1)
    ys, xs = torch.meshgrid(torch.linspace(-1, 1, H), torch.linspace(-1, 1, W), indexing="ij")
    depths = torch.stack([2.0 + 0.2 * torch.sin(3 * xs + i + seed) * torch.cos(2 * ys) for i in range(n)])
    return GroundTruth(depths, Cameras(ext, K, W, H))


def noisy_prior(gt: GroundTruth, seed: int, scale: float = 1.0) -> Prior:
    """The ground truth, bent per view (depth x 1.0 / 1.04, a smooth wave), in another similarity frame."""
    g = torch.Generator().manual_seed(seed)
    pts = gt.points()
    n = pts.shape[0]
    centres = gt.cameras.centers
    bend = torch.tensor([1.0, 1.04])[:n, None, None, None]
    wave = 0.03 * torch.sin(pts[..., :1] * 7 + float(torch.rand(1, generator=g)))
    pts = centres[:, None, None] + (pts - centres[:, None, None]) * bend + wave
    sim = Sim3(scale, axis_angle_to_matrix(torch.tensor([0.1, -0.2, 0.05])), torch.tensor([0.5, 0.0, -1.0]))
    cams = Cameras(sim.transform_extrinsics(gt.cameras.extrinsics), gt.cameras.intrinsics, W, H)
    return Prior(apply_sim3(sim, pts), torch.ones(gt.depths.shape), cams)


def write_window(root, seed: int, scale: float = 1.0) -> None:
    from ggpt.io.prior import write_prior
    from ggpt.io.scene import write_scene
    from ggpt.refine.synthetic_sfm import SyntheticSfMConfig, synthetic_sfm
    from ggpt.train.windows import save_sfm

    gt = bumpy_gt(seed=seed)
    prior = noisy_prior(gt, seed, scale)
    g = torch.Generator().manual_seed(seed)
    views = Views(torch.rand(2, H, W, 3, generator=g), ["a", "b"], [(W, H)] * 2)
    write_scene(Scene(views, gt, None), root)
    write_prior(prior, root / "prior.npz")
    sfm = synthetic_sfm(gt, prior, views, SyntheticSfMConfig(points_per_view=3000, seed=seed))
    save_sfm(sfm, root / "xs_vggt.pt", {"xs_source": "synthetic (test)"})


@pytest.fixture(scope="session")
def train_data(tmp_path_factory):
    """A data folder with windows 000000 and 000001 (vggt profile), prepared once."""
    from ggpt.train.data import WindowSet

    root = tmp_path_factory.mktemp("windows")
    torch.set_num_threads(1)
    for i in range(2):
        write_window(root / f"{i:06d}", seed=i)
    WindowSet(root)  # writes prep_vggt.pt beside each window
    return root
