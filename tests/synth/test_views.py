"""View sampling: connected covisibility, no camera inside geometry, no view of nothing."""

import numpy as np
import pytest
import torch

from ggpt.synth.correspondence import covisibility, is_connected
from ggpt.synth.families import make_world
from ggpt.synth.render import Renderer
from ggpt.synth.views import ViewSampling, look_at, sample_cameras


def test_look_at_is_opencv():
    E = look_at(np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 1.0]))
    R = E[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(R[2], [1, 0, 0], atol=1e-12)  # z forward
    np.testing.assert_allclose(R[1], [0, 0, -1], atol=1e-12)  # y down (world z up)
    np.testing.assert_allclose(E[:3, :3] @ [0, 0, 1.0] + E[:3, 3], [0, 0, 0], atol=1e-12)


@pytest.mark.parametrize("family,seed", [("indoor", 0), ("indoor", 7), ("outdoor", 1), ("object", 2)])
def test_sampled_views_are_connected_and_valid(family, seed):
    world = make_world(family, seed)
    r = Renderer(world)
    cfg = ViewSampling(width=64, height=48, probe_width=48)
    cams = sample_cameras(world, r, 6, np.random.default_rng(seed), cfg)
    depths = torch.stack([torch.from_numpy(r.depth(cams.extrinsics[i].numpy(), cams.intrinsics[i].numpy(), 64, 48))
                          for i in range(len(cams))])
    for c in cams.centers.numpy():
        assert world.camera_ok(c, margin=0.1)
    valid = (depths > 0).float().mean((1, 2))
    assert (valid >= world.meta["min_valid"] * 0.8).all()
    ov = covisibility(depths, cams)
    assert is_connected(ov > 0.1)
