"""The simulated prior: exact with zero error, consistent points and cameras, VGGT-like errors."""

import numpy as np
import pytest
import torch

from ggpt.geometry import pixel_grid, project, umeyama, apply_sim3
from ggpt.prior.simulated import PROFILES, SimulatedProfile, fill_depth, simulate_prior, unproject_prior_depth
from ggpt.synth.views import look_at
from ggpt.types import Cameras, GroundTruth

W, H = 64, 48


@pytest.fixture(scope="module")
def gt():
    """Three views of a box-shaped room (analytic depth: a floor plane plus a step)."""
    K = torch.tensor([[50.0, 0, 31.5], [0, 50.0, 23.5], [0, 0, 1]])
    E = torch.tensor(np.stack([look_at(np.array([x, -3.0, 1.6]), np.array([0.0, 0.0, 0.0])) for x in (-0.5, 0.0, 0.6)]),
                     dtype=torch.float32)
    cams = Cameras(E, K.expand(3, 3, 3).clone(), W, H)
    depths = []
    for e in E.double():
        R, t = e[:3, :3], e[:3, 3]
        c = -R.T @ t
        pix = pixel_grid(H, W, dtype=torch.float64).reshape(-1, 2)
        d = torch.cat([pix, torch.ones(len(pix), 1, dtype=torch.float64)], 1) @ torch.linalg.inv(K.double()).T @ R
        s = (0.0 - c[2]) / d[:, 2]  # floor z = 0
        hit = c + s[:, None] * d
        box = (hit[:, 0].abs() < 0.5) & (hit[:, 1].abs() < 0.5)
        s = torch.where(box, (0.3 - c[2]) / d[:, 2], s)  # a raised block, discontinuities at its edges
        s = torch.where(s > 0, s, torch.zeros_like(s))
        depths.append(s.reshape(H, W).float())
    depths = torch.stack(depths)
    depths[0, :3, :5] = 0  # a hole
    return GroundTruth(depths, cams)


def test_zero_profile_reproduces_ground_truth_after_similarity(gt):
    prior = simulate_prior(gt, None, SimulatedProfile.zero(), seed=3)
    valid = gt.valid
    sim = umeyama(prior.points[valid].double(), gt.points()[valid].double())
    err = (apply_sim3(sim, prior.points[valid].double()) - gt.points()[valid].double()).norm(dim=-1)
    assert err.max() < 1e-4
    assert abs(sim.scale - 1) > 1e-3 or sim.R.diagonal().sum() < 2.99  # it really was moved to another frame


def test_points_are_consistent_with_prior_cameras(gt):
    prior = simulate_prior(gt, None, "vggt", seed=0)
    n = len(prior)
    uv, z = project(prior.points.reshape(n, -1, 3), prior.cameras.extrinsics, prior.cameras.intrinsics)
    grid = pixel_grid(H, W).reshape(1, -1, 2).expand(n, -1, -1)
    assert (uv - grid).abs().max() < 1e-2
    assert (z > 0).all()
    torch.testing.assert_close(unproject_prior_depth(prior).reshape(n, -1), z)


def test_vggt_profile_has_errors_and_is_deterministic(gt):
    a = simulate_prior(gt, None, "vggt", seed=1)
    b = simulate_prior(gt, None, "vggt", seed=1)
    c = simulate_prior(gt, None, "vggt", seed=2)
    torch.testing.assert_close(a.points, b.points)
    assert not torch.allclose(a.points, c.points)
    valid = gt.valid
    sim = umeyama(a.points[valid].double(), gt.points()[valid].double())
    err = (apply_sim3(sim, a.points[valid].double()) - gt.points()[valid].double()).norm(dim=-1)
    assert err.median() > 0.005  # metres: a few millimetres at least


def test_confidence_lower_at_edges_and_holes(gt):
    prior = simulate_prior(gt, None, "vggt", seed=0)
    assert (prior.conf >= 1).all()
    d = gt.depths[1]
    gy, gx = torch.gradient(torch.log(d.clamp_min(1e-3)))
    edge = (gx.abs() + gy.abs()) > 0.1
    assert prior.conf[1][edge].mean() < prior.conf[1][~edge].mean()
    assert prior.conf[0, :3, :5].max() < prior.conf[0].median()


def test_profiles_are_ordered():
    assert PROFILES["pi3"].rotation_deg < PROFILES["vggt"].rotation_deg
    assert PROFILES["mapanything"].depth_scale > PROFILES["vggt"].depth_scale
    with pytest.raises(ValueError, match="unknown simulated-prior profile"):
        simulate_prior(GroundTruth(torch.ones(1, 4, 4), Cameras(torch.eye(4)[None], torch.eye(3)[None], 4, 4)),
                       profile="nope")


def test_fill_depth_nearest_and_far():
    d = np.array([[1.0, 0.0, 2.0], [1.0, 1.0, 2.0]], np.float32)
    np.testing.assert_array_equal(fill_depth(d)[0, 1] in (1.0, 2.0), True)
    assert fill_depth(d, far_background=True)[0, 1] >= 1.5 * 2.0 * 0.9


def test_backend_registry(gt):
    from ggpt.prior import get_backend
    from ggpt.types import Scene, Views

    views = Views(torch.rand(3, H, W, 3), ["a", "b", "c"], [(W, H)] * 3)
    prior = get_backend("simulated")(Scene(views, gt), "pi3", 5)
    assert prior.points.shape == (3, H, W, 3)
    with pytest.raises(ValueError, match="needs ground truth"):
        get_backend("simulated")(Scene(views))
    with pytest.raises(ValueError, match="unknown prior backend"):
        get_backend("nope")
