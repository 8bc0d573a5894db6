from dataclasses import replace
from types import SimpleNamespace

import pytest
import torch

from ggpt.sfm.anchors import AnchorConfig, saliency, select_anchors
from ggpt.sfm.bench import camera_errors
from ggpt.sfm.bundle_adjustment import BAConfig, _ceres, _ceres_summary, bundle_adjust
from ggpt.sfm.masks import match_masks
from ggpt.sfm.synthetic import box_room, perturb_cameras
from ggpt.sfm.tracks import tracks_from_anchors


@pytest.fixture(scope="module")
def room():
    return box_room(4, 128, 96)


def _ba_inputs(room, per_view=256):
    m_ba, _ = match_masks(room.matches)
    views, pix = select_anchors(saliency(room.views.gray()), room.matches.per_view_any(m_ba), AnchorConfig(per_view=per_view))
    tracks = tracks_from_anchors(room.matches, m_ba, views, pix)
    return tracks, room.points[views, pix[:, 1], pix[:, 0]]


@pytest.mark.parametrize("model,shared", [("SIMPLE_PINHOLE", True), ("PINHOLE", False)])
def test_ba_recovers_perturbed_cameras_from_exact_tracks(room, model, shared):
    tracks, points = _ba_inputs(room)
    prior_cams = perturb_cameras(room.cameras, rot_deg=1.0, trans=0.05)
    prior_cams.intrinsics[:, :2, :2] *= 1.02  # and a 2 % focal error
    points = points + 0.05 * torch.randn_like(points)  # the prior's points are off too
    before = camera_errors(prior_cams, room.cameras)
    assert before["rel_rot_deg"] > 1.0 and before["centre"] > 0.03
    res = bundle_adjust(prior_cams, points, tracks, config=BAConfig(camera_model=model, shared_camera=shared))
    assert res.converged and res.final_cost < res.initial_cost
    after = camera_errors(res.cameras, room.cameras)
    assert after["rel_rot_deg"] < 1e-3
    assert after["centre"] < 1e-3
    assert after["focal_rel"] < 1e-3
    # the gauge keeps the result in the prior's frame: the first camera does not move
    assert torch.allclose(res.cameras.extrinsics[0], prior_cams.extrinsics[0], atol=1e-5)


def test_ba_with_too_few_tracks_keeps_the_prior(room, caplog):
    tracks, points = _ba_inputs(room, per_view=4)
    prior_cams = perturb_cameras(room.cameras)
    res = bundle_adjust(prior_cams, points, tracks, config=BAConfig(min_tracks=100))
    assert not res.converged and res.cameras is prior_cams
    assert "keeping the prior" in caplog.text


def test_ba_only_moves_the_listed_views(room):
    tracks, points = _ba_inputs(room)
    prior_cams = perturb_cameras(room.cameras)
    res = bundle_adjust(prior_cams, points, tracks, views=[0, 1, 2])
    assert res.converged
    assert torch.equal(res.cameras.extrinsics[3], prior_cams.extrinsics[3])
    assert torch.equal(res.cameras.intrinsics[3], prior_cams.intrinsics[3])
    assert not torch.allclose(res.cameras.extrinsics[1], prior_cams.extrinsics[1], atol=1e-4)


def test_pycolmap_shims_accept_both_layouts():
    old = SimpleNamespace(loss_function_type=None, solver_options=SimpleNamespace())  # 3.12: flat options
    new = SimpleNamespace(ceres=old)  # 4.x: Ceres options under .ceres
    assert _ceres(old) is old and _ceres(new) is old
    summary = SimpleNamespace(final_cost=1.0)
    assert _ceres_summary(summary) is summary and _ceres_summary(SimpleNamespace(ceres_summary=summary)) is summary


def test_the_focal_prior_residuals_and_jacobian_match_a_slow_twin():
    import numpy as np

    from ggpt.sfm.bundle_adjustment import _focal_prior_cost

    sigma = 0.005
    for f0, idx, params in (((412.0,), (0,), np.array([420.0, 259.0, 194.0])),  # SIMPLE_PINHOLE f
                            ((412.0, 409.0), (0, 1), np.array([420.0, 405.0, 259.0, 194.0]))):  # PINHOLE fx, fy
        m, n = len(idx), len(params)
        cost = _focal_prior_cost(f0, idx, sigma, n)
        assert cost.num_residuals() == m and list(cost.parameter_block_sizes()) == [n]
        res, jac = np.zeros(m), np.zeros(m * n)
        assert cost.Evaluate([params], res, [jac])
        for r, (j, f) in enumerate(zip(idx, f0)):  # the written-out residuals
            assert res[r] == pytest.approx((params[j] - f) / (sigma * f))
        h = 1e-3  # central differences of the residuals, one parameter at a time
        for j in range(n):
            up, down, r_up, r_down = params.copy(), params.copy(), np.zeros(m), np.zeros(m)
            up[j] += h
            down[j] -= h
            cost.Evaluate([up], r_up, None)
            cost.Evaluate([down], r_down, None)
            assert np.allclose(jac.reshape(m, n)[:, j], (r_up - r_down) / (2 * h), atol=1e-9)


@pytest.mark.parametrize("model,shared", [("SIMPLE_PINHOLE", True), ("PINHOLE", False)])
def test_a_prior_on_the_focal_holds_it_only_as_far_as_the_tracks_are_indifferent(room, model, shared):
    tracks, points = _ba_inputs(room)
    prior_cams = perturb_cameras(room.cameras, rot_deg=1.0, trans=0.05)
    prior_cams.intrinsics[:, :2, :2] *= 1.02  # a 2 % focal error the exact tracks observe
    f_start = float(prior_cams.intrinsics[:, 0, 0].mean())

    def focal_error(config):
        config = replace(config, camera_model=model, shared_camera=shared)
        res = bundle_adjust(prior_cams, points, tracks, config=config)
        assert res.converged and res.info["focal_prior"] == (config.focal_prior if config.refine_focal else 0.0)
        f = res.cameras.intrinsics[:, :2, :2].diagonal(dim1=1, dim2=2)  # (N, 2) fx, fy of every view
        true = room.cameras.intrinsics[:, :2, :2].diagonal(dim1=1, dim2=2)
        start = prior_cams.intrinsics[:, :2, :2].diagonal(dim1=1, dim2=2).mean(0) if shared else \
            prior_cams.intrinsics[:, :2, :2].diagonal(dim1=1, dim2=2)
        worst = lambda x: float(x[x.abs().argmax() // x.shape[1], x.abs().argmax() % x.shape[1]])  # noqa: E731
        return worst(f / true - 1.0), worst(f / start - 1.0)

    free, _ = focal_error(BAConfig())
    _, held = focal_error(BAConfig(focal_prior=1e-6))  # a prior far tighter than anything the tracks say
    assert abs(free) < 1e-3 and abs(held) < 1e-4
    # in between, the tighter the prior, the nearer the start the focal ends (the room's walls are
    # shallow, so its few tracks observe the focal weakly: 5 % -> 0.2 % off, 1 % -> 1.4 % off)
    loose, _ = focal_error(BAConfig(focal_prior=0.05))
    tight, _ = focal_error(BAConfig(focal_prior=0.01))
    # (every view's fx and fy, the worst one; with a camera per view each focal is seen by fewer tracks)
    assert abs(free) < loose < min(tight, 0.02 - 1e-3) and tight < 0.025
    _, fixed = focal_error(BAConfig(refine_focal=False, focal_prior=0.01))  # no prior without a free focal
    assert fixed == pytest.approx(0.0, abs=1e-6)


def test_without_the_means_for_a_focal_prior_the_focal_stays_fixed_and_the_log_says_so(room, monkeypatch, caplog):
    import ggpt.sfm.bundle_adjustment as ba

    tracks, points = _ba_inputs(room)
    prior_cams = perturb_cameras(room.cameras, rot_deg=1.0, trans=0.05)
    prior_cams.intrinsics[:, :2, :2] *= 1.02
    monkeypatch.setattr(ba, "_can_take_prior", lambda pycolmap: False)
    res = bundle_adjust(prior_cams, points, tracks, config=BAConfig(focal_prior=0.01))
    assert res.converged and not res.info["refine_focal"] and res.info["focal_prior"] == 0.0
    assert torch.allclose(res.cameras.intrinsics[:, 0, 0], prior_cams.intrinsics[:, 0, 0].mean().expand(4))
    assert "cannot take a prior on the focal" in caplog.text


def test_a_rotation_prior_holds_the_views_as_tightly_as_it_is_told(room):
    """Tight, BA keeps every rotation at its start; loose, it corrects them as freely as without it."""
    tracks, points = _ba_inputs(room)
    start = perturb_cameras(room.cameras, rot_deg=1.0, trans=0.0)

    def adjusted(sigma):
        return bundle_adjust(start, points, tracks, config=BAConfig(rotation_prior_deg=sigma, refine_focal=False)).cameras

    free, loose, tight = (camera_errors(adjusted(s), room.cameras)["rel_rot_deg"] for s in (0.0, 5.0, 1e-3))
    assert free < 0.1 and loose < 1.5 * free + 0.02
    assert camera_errors(adjusted(1e-3), start)["rel_rot_deg"] < 0.05 < camera_errors(start, room.cameras)["rel_rot_deg"]
    assert tight > 0.5 * camera_errors(start, room.cameras)["rel_rot_deg"]


def test_the_rotation_prior_residual_is_its_formula():
    """The slow twin: 2 (q - q0) / sigma (radians) on the quaternion, nothing on the translation."""
    import numpy as np

    pytest.importorskip("pyceres")
    from ggpt.sfm.bundle_adjustment import _rotation_prior_cost

    p0 = np.array([0.1, -0.2, 0.05, 0.97, 1.0, 2.0, 3.0])
    p = p0 + np.array([0.01, 0.0, -0.02, 0.0, 5.0, 5.0, 5.0])
    cost = _rotation_prior_cost(p0, 2.0)
    res, jac = np.zeros(4), [np.zeros(28)]
    assert cost.Evaluate([p], res, jac)
    w = 2 / np.radians(2.0)
    assert np.allclose(res, w * (p - p0)[:4])
    J = jac[0].reshape(4, 7)
    assert np.allclose(J[:, :4], w * np.eye(4)) and not J[:, 4:].any()
