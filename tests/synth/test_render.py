"""The Embree renderer against trimesh's pure-numpy ray/triangle intersector."""

import numpy as np
import pytest
from trimesh.ray.ray_triangle import RayMeshIntersector

from ggpt.synth.families import make_world
from ggpt.synth.render import CameraModel, Renderer
from ggpt.synth.views import look_at

W, H = 64, 48
K = np.array([[50.0, 0, 31.5], [0, 50.0, 23.5], [0, 0, 1]])


@pytest.fixture(scope="module")
def room():
    world = make_world("indoor", 3)
    W_, D_, H_ = world.meta["size"]
    E = look_at(np.array([W_ * 0.3, D_ * 0.3, 1.5]), np.array([W_ * 0.7, D_ * 0.8, 1.0]))
    return world, Renderer(world), E


def _reference_depth(world, E, pixels):
    """z-depth at (x, y) pixels by trimesh's numpy intersector (nearest hit along each ray)."""
    mesh = world.trimesh()
    R, t = E[:3, :3], E[:3, 3]
    c = -R.T @ t
    d_cam = np.concatenate([pixels, np.ones((len(pixels), 1))], 1) @ np.linalg.inv(K).T
    d = d_cam @ R
    locs, ray_idx, _ = RayMeshIntersector(mesh).intersects_location(np.repeat(c[None], len(d), 0), d,
                                                                   multiple_hits=True)
    z = np.full(len(d), np.inf)
    depth = (locs - c) @ R[2]
    np.minimum.at(z, ray_idx, depth)
    return z


def test_depth_matches_reference_intersector(room):
    world, r, E = room
    depth = r.depth(E, K, W, H)
    rng = np.random.default_rng(0)
    pix = np.stack([rng.integers(0, W, 40), rng.integers(0, H, 40)], 1).astype(np.float64)
    ref = _reference_depth(world, E, pix)
    got = depth[pix[:, 1].astype(int), pix[:, 0].astype(int)]
    assert np.isfinite(ref).all() and (got > 0).all()
    np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-4)


def test_render_image_and_depth_agree(room):
    world, r, E = room
    img, depth = r.render(E, K, W, H, np.random.default_rng(1))
    assert img.shape == (H, W, 3) and img.dtype == np.float32
    assert 0.0 <= img.min() and img.max() <= 1.0 and img.std() > 0.02
    np.testing.assert_array_equal(depth, r.depth(E, K, W, H))


def test_render_deterministic_without_rng(room):
    _, r, E = room
    a, _ = r.render(E, K, W, H, None, CameraModel())
    b, _ = r.render(E, K, W, H, None, CameraModel())
    np.testing.assert_array_equal(a, b)


def test_sky_is_invalid_depth():
    world = make_world("outdoor", 0)
    r = Renderer(world)
    lo, hi = world.free_box
    c = (lo + hi) / 2
    E = look_at(c, c + np.array([0.0, 0.3, 1.0]))  # looking up into the sky
    _, depth = r.render(E, K, W, H)
    assert (depth == 0).mean() > 0.2
    assert np.isfinite(depth).all()
