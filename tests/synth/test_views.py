"""View sampling: connected covisibility, no camera inside geometry, no view of nothing; camera rings."""

import numpy as np
import pytest
import torch

from ggpt.synth.correspondence import covisibility, is_connected
from ggpt.synth.families import make_world
from ggpt.synth.render import Renderer
from ggpt.synth.views import RingSampling, ViewSampling, look_at, ring_radius, sample_cameras, sample_ring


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


@pytest.mark.parametrize("n,seed", [(4, 0), (8, 1), (16, 2), (16, 3)])  # seed 3 draws 34.6 deg: capped
def test_ring_cameras_lie_on_a_ring_with_the_drawn_spacing(n, seed):
    world = make_world("ring", seed)
    cfg = ViewSampling(width=64, height=48, fov_deg=(15.0, 45.0))
    cams = sample_ring(world, n, np.random.default_rng(seed), cfg, RingSampling())
    K = cams.intrinsics.numpy()
    assert np.allclose(K, K[0])
    fov = np.rad2deg(2 * np.arctan(32 / K[0, 0, 0]))
    assert 15 <= fov <= 45
    rel = cams.centers.numpy() - world.meta["center"]
    radius = np.linalg.norm(rel[:, :2], axis=1)
    assert radius.std() < 0.1 * radius.mean()
    assert rel[:, 2].std() < 0.06 * radius.mean() and (rel[:, 2] > 0).all()
    steps = np.rad2deg(np.angle(np.exp(1j * np.diff(np.arctan2(rel[:, 1], rel[:, 0])))))
    spacing = np.abs(steps.mean())
    assert (np.sign(steps) == np.sign(steps[0])).all()
    assert np.abs(np.abs(steps) - spacing).max() < 5
    assert 19 <= spacing <= min(46, 360 / n + 1)
    axis = cams.extrinsics[:, 2, :3].numpy()  # optical axes in the world frame
    to_center = -rel / np.linalg.norm(rel, axis=1, keepdims=True)
    assert np.rad2deg(np.arccos(np.clip((axis * to_center).sum(1), -1, 1))).max() < 5


def test_ring_object_fills_half_the_image_or_more():
    world = make_world("ring", 3)
    cfg = ViewSampling(width=64, height=48, fov_deg=(15.0, 45.0))
    cams = sample_ring(world, 8, np.random.default_rng(3), cfg, RingSampling(fill=(0.6, 0.6)))
    r = Renderer(world)
    span = []
    for i in range(len(cams)):
        cols = np.flatnonzero((r.depth(cams.extrinsics[i].numpy(), cams.intrinsics[i].numpy(), 64, 48) > 0).any(0))
        assert len(cols) and cols[0] > 0 and cols[-1] < 63  # seen whole, not cropped at the sides
        span.append((cols[-1] - cols[0] + 1) / 64)
    assert 0.5 <= max(span) <= 0.7
    assert min(span) >= 0.3


def test_ring_radius_against_a_sphere():
    a = np.linspace(0, 2 * np.pi, 400)
    v = np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], 1)  # unit circle: 2 m wide from any side, flat
    K = np.array([[100.0, 0, 49.5], [0, 100.0, 39.5], [0, 0, 1]])
    r = ring_radius(v, np.zeros(3), np.array([0.0, 1.0]), K, 100, 80, 0.5)
    assert r == pytest.approx(2 * 100 / (0.5 * 100), rel=1e-3)  # 2 m spans 50 px at r = 4 m


def test_fit_object_stands_back_at_a_narrow_field_of_view():
    world = make_world("object", 2)
    r = Renderer(world)
    cfg = ViewSampling(width=64, height=48, probe_width=48, fov_deg=(15.0, 16.0), fit_object=True)
    cams = sample_cameras(world, r, 6, np.random.default_rng(2), cfg)
    dist = np.linalg.norm(cams.centers.numpy() - world.meta["center"], axis=1)
    assert dist.min() > 3.5 * world.meta["radius"][0]  # about 4.6 x farther than at 65 degrees
    depths = torch.stack([torch.from_numpy(r.depth(cams.extrinsics[i].numpy(), cams.intrinsics[i].numpy(), 64, 48))
                          for i in range(len(cams))])
    assert ((depths > 0).float().mean((1, 2)) >= world.meta["min_valid"] * 0.8).all()
    assert is_connected(covisibility(depths, cams) > 0.1)
