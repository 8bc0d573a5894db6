import math

import numpy as np
import pytest
import torch

from ggpt.eval import accuracy_completeness, auc, depth_metrics, evaluate_points, pose_auc, relative_pose_errors
from ggpt.geometry import axis_angle_to_matrix, apply_sim3
from ggpt.geometry.align import Sim3
from ggpt.types import Cameras, GroundTruth


def test_auc_of_hand_built_errors():
    # errors in metres; thresholds 1..5 cm
    e = torch.tensor([0.005, 0.015, 0.025, 0.045, 0.2])
    # recall@1..5cm = 1/5, 2/5, 3/5, 3/5, 4/5 -> mean = 13/25
    assert auc(e, 5, unit=0.01) == pytest.approx(100 * 13 / 25)
    # non-finite errors count as failures
    assert auc(torch.tensor([0.0, float("nan")]), 1, unit=0.01) == pytest.approx(50.0)


def test_depth_metrics_hand_computed():
    gt = torch.tensor([1.0, 2.0, 4.0, 5.0])
    pred = torch.tensor([1.005, 2.1, 4.0, 5.0])
    valid = torch.tensor([True, True, True, False])
    m = depth_metrics(pred, gt, valid)
    assert m["depth_rel"] == pytest.approx(100 * (0.005 + 0.05 + 0) / 3, rel=1e-6)
    assert m["depth_inlier_1.01"] == pytest.approx(200 / 3)
    assert m["depth_inlier_1.03"] == pytest.approx(200 / 3)


def cams(ext: torch.Tensor) -> Cameras:
    K = torch.tensor([[100.0, 0, 50], [0, 100, 40], [0, 0, 1]]).repeat(len(ext), 1, 1)
    return Cameras(ext, K, 100, 80)


def ring(n: int) -> torch.Tensor:
    E = torch.eye(4).repeat(n, 1, 1)
    for i in range(n):
        E[i, :3, :3] = axis_angle_to_matrix(torch.tensor([0.0, 0.3 * i, 0.0]))
        E[i, :3, 3] = torch.tensor([0.5 * i, 0.1, 2.0])
    return E


def test_pose_auc_identical_cameras_is_100():
    E = ring(5)
    out = pose_auc(cams(E), cams(E.clone()))
    assert out == {"pose_auc1": pytest.approx(100), "pose_auc5": pytest.approx(100), "pose_auc10": pytest.approx(100)}


def test_pose_auc_is_invariant_to_similarity():
    E = ring(4)
    sim = Sim3(3.0, axis_angle_to_matrix(torch.tensor([0.2, 0.4, -0.3])), torch.tensor([1.0, 2.0, 3.0]))
    out = pose_auc(cams(sim.transform_extrinsics(E)), cams(E))
    assert out["pose_auc1"] == pytest.approx(100)


def test_pose_auc_known_perturbation():
    # rotate camera 2 of 3 by 3.5 degrees about its own optical axis: pairs (0,2) and (1,2) get a
    # rotation error of 3.5 deg; their translation directions change too, so compute them by hand
    E = ring(3)
    P = E.clone()
    Rz = axis_angle_to_matrix(torch.tensor([0.0, 0.0, math.radians(3.5)]))
    P[2, :3, :3] = Rz @ E[2, :3, :3]
    P[2, :3, 3] = Rz @ E[2, :3, 3]  # a rotation of the camera frame: centre unchanged
    r, t = relative_pose_errors(P, E)
    assert torch.allclose(r, torch.tensor([0.0, 3.5, 3.5], dtype=r.dtype), atol=1e-3)
    # relative translation t_ij = t_j - R_ij t_i is rotated by Rz for pairs ending in view 2
    err = torch.maximum(r, t)
    expected5 = 100 * np.mean([(err < k).float().mean().item() for k in range(1, 6)])
    # by hand: pair (0,1) has error 0 (< every threshold); pairs (0,2), (1,2) have max(3.5, t) errors
    assert float(t[0]) == pytest.approx(0.0, abs=1e-3)
    assert float(t[1]) <= 3.5 + 1e-3 and float(t[2]) <= 3.5 + 1e-3
    assert pose_auc(cams(P), cams(E))["pose_auc5"] == pytest.approx(expected5)
    # errors 0, 3.5, 3.5 -> recall@1..5 = 1/3, 1/3, 1/3, 1, 1 -> 60 %
    assert expected5 == pytest.approx(100 * (1 / 3 * 3 + 2) / 5)
    assert pose_auc(cams(P), cams(E))["pose_auc1"] == pytest.approx(100 / 3)


def test_accuracy_completeness():
    gt = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]])
    pred = np.array([[0.005, 0, 0], [1.02, 0, 0], [10, 0, 0]])
    acc, comp = accuracy_completeness(pred, gt, 0.01)
    assert acc == pytest.approx(100 / 3)
    assert comp == pytest.approx(25.0)


def test_evaluate_points_of_similarity_transformed_truth_is_perfect():
    E = ring(3)
    c = cams(E)
    depths = torch.rand(3, 80, 100) + 2
    depths[:, :5] = 0  # invalid rows are ignored
    gt = GroundTruth(depths, c)
    sim = Sim3(0.4, axis_angle_to_matrix(torch.tensor([0.1, 0.2, 0.3])), torch.tensor([0.5, 0.0, -1.0]))
    pts = apply_sim3(sim, gt.points())
    pred_cams = cams(sim.transform_extrinsics(E))
    m = evaluate_points(pts, gt, pred_cams)
    assert m["auc5"] == pytest.approx(100) and m["auc10"] == pytest.approx(100)
    assert m["depth_rel"] < 1e-3 and m["depth_inlier_1.01"] == pytest.approx(100)
    assert m["pose_auc1"] == pytest.approx(100)


def test_evaluate_sparse_of_similarity_transformed_truth():
    from ggpt.eval.metrics import evaluate_sparse, first_observations

    E = ring(2)
    c = Cameras(E, torch.tensor([[50.0, 0, 24.5], [0, 50, 19.5], [0, 0, 1]]).repeat(2, 1, 1), 50, 40)
    gt = GroundTruth(torch.rand(2, 40, 50) + 2, c)
    pts_gt = gt.points()
    sel_v = torch.tensor([0, 0, 1, 1, 0])
    sel_px = torch.tensor([[3, 4], [10, 20], [30, 5], [49, 39], [25, 25]])
    sim = Sim3(0.3, axis_angle_to_matrix(torch.tensor([0.3, 0.1, 0.0])), torch.tensor([1.0, 2.0, 3.0]))
    truth = pts_gt[sel_v, sel_px[:, 1], sel_px[:, 0]]
    pts = apply_sim3(sim.inverse(), truth)
    pts[4] += 1.0  # one point 1 m (in the sparse frame; 0.3 m metric) off
    # observations: every point seen at its pixel in its view, and once more elsewhere
    obs_point = torch.arange(5).repeat(2)
    obs_view = torch.cat([sel_v, 1 - sel_v])
    obs_pixel = torch.cat([sel_px, torch.zeros(5, 2, dtype=torch.long)]).float()
    view, pix = first_observations(obs_point, obs_view, obs_pixel, 5)
    order_ok = view == torch.minimum(sel_v, 1 - sel_v)
    assert order_ok.all()  # the lower view index comes first
    m = evaluate_sparse(pts, sel_v, sel_px, gt, thresholds=(0.01,))
    assert m["accuracy_1cm"] == pytest.approx(80.0)


def noisy_prediction(n: int = 4, seed: int = 0):
    """Ground truth of a ring and a prediction with per-view point noise and pose errors (view 3 the worst)."""
    g = torch.Generator().manual_seed(seed)
    E = ring(n)
    gt = GroundTruth(torch.rand(n, 80, 100, generator=g) + 2, cams(E))
    noise = torch.tensor([0.002, 0.01, 0.02, 0.2])[:n, None, None, None]
    pts = gt.points() + noise * torch.randn(n, 80, 100, 3, generator=g)
    P = E.clone()
    for i in range(1, n):
        P[i, :3, :3] = axis_angle_to_matrix(torch.tensor([0.0, 0.0, math.radians(1.5 * i)])) @ E[i, :3, :3]
    return gt, pts, cams(P)


def test_a_missing_view_is_a_miss_by_hand():
    from ggpt.eval.metrics import expand_views

    E = ring(3)
    gt = GroundTruth(torch.rand(3, 80, 100) + 2, cams(E))
    points, cameras, present = expand_views(gt.points()[[0, 1]], cams(E[[0, 1]]), [0, 1], 3)
    assert present.tolist() == [True, True, False] and torch.isnan(points[2]).all()
    m = evaluate_points(points, gt, cameras, present=present)
    # two thirds of the pixels exact, one third failed; one of three pairs exact
    assert m["auc5"] == pytest.approx(200 / 3, abs=1e-3) and m["depth_inlier_1.01"] == pytest.approx(200 / 3)
    assert m["depth_rel"] == pytest.approx(100 / 3, abs=1e-3)  # a missing depth is 0: relative error 1
    assert m["pose_auc5"] == pytest.approx(100 / 3)


@pytest.mark.parametrize("dropped", [0, 1, 2, 3])
def test_leaving_any_view_out_never_raises_a_score(dropped):
    from ggpt.eval.metrics import expand_views

    gt, pts, pred = noisy_prediction()
    whole = evaluate_points(pts, gt, pred)
    keep = [i for i in range(4) if i != dropped]
    points, cameras, present = expand_views(pts[keep], pred.subset(keep), keep, 4)
    part = evaluate_points(points, gt, cameras, present=present)
    for key in ("auc5", "auc10", "depth_inlier_1.01", "depth_inlier_1.03", "pose_auc1", "pose_auc5", "pose_auc10"):
        assert part[key] <= whole[key] + 1e-9, key
    assert part["depth_rel"] >= whole["depth_rel"]
    assert part["pose_auc10"] < whole["pose_auc10"]  # and it costs: its pairs fail


def test_cameras_only_ground_truth_scores_poses_and_no_points():
    E = ring(3)
    gt = GroundTruth(torch.zeros(3, 80, 100), cams(E))  # no depth: every pixel invalid
    m = evaluate_points(torch.rand(3, 80, 100, 3), gt, cams(E.clone()))
    assert m["pose_auc5"] == pytest.approx(100)
    assert all(m[k] is None for k in ("auc5", "auc10", "depth_rel", "depth_inlier_1.03", "median_error_cm"))
