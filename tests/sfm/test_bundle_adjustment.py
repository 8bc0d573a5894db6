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
