import json

import pytest
import torch

from ggpt.io.scene import write_scene
from ggpt.sfm.bench import bench_scenes, camera_errors, compare_dlt_with_pycolmap, synthetic_tracks
from ggpt.sfm.pipeline import SfMConfig
from ggpt.sfm.synthetic import box_room, perturb_cameras
from ggpt.types import GroundTruth, Scene


def test_camera_errors_are_gauge_free_and_exact_for_known_perturbations():
    room = box_room(4, 32, 24)
    cams = room.cameras
    # a similarity of the whole rig (rotate, move, scale the world) changes nothing
    R = torch.tensor([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    M = torch.eye(4)
    M[:3, :3], M[:3, 3] = R, torch.tensor([1.0, 2.0, 3.0])
    moved = cams.extrinsics @ torch.linalg.inv(M)
    moved[:, :3, 3] *= 2.0
    e = camera_errors(type(cams)(moved, cams.intrinsics, 32, 24), cams)
    assert e["rel_rot_deg"] < 1e-4 and e["centre"] < 1e-5 and e["focal_rel"] == 0
    one = perturb_cameras(cams, rot_deg=1.0, trans=0.0)
    assert 1.0 < camera_errors(one, cams)["rel_rot_deg"] <= 2.0 + 1e-6  # two views each rotated by 1°


def test_dlt_is_as_accurate_as_pycolmap_on_the_same_tracks():
    X, uv, vis, cams = synthetic_tracks(600, noise_px=0.5)
    r = compare_dlt_with_pycolmap(X, uv, vis, cams, colmap_points=300, repeats=1)
    assert r["num_compared"] >= 290
    assert r["error_ratio"] < 1.05 and r["dlt_median_err"] < 0.05


def test_bench_scenes_reports_ba_against_ground_truth(tmp_path):
    room = box_room(3, 96, 72)
    depths = torch.einsum("nij,nhwj->nhwi", room.cameras.R, room.points)[..., 2] + room.cameras.t[:, None, None, 2]
    prior = room.prior(perturb_cameras(room.cameras, 0.5, 0.02))
    write_scene(Scene(room.views, GroundTruth(depths, room.cameras), prior), tmp_path / "s1")
    rows = bench_scenes(tmp_path, SfMConfig(), width=96)
    row = rows["s1"]
    # the matcher's accuracy is not this room's to test: the row has to be complete and finite
    assert row["num_points"] > 1000 and row["guided_fraction"] > 0.1
    assert {"time_match_s", "time_ba_s", "time_dlt_s", "ba_rel_rot_deg", "prior_rel_rot_deg", "ba_centre",
            "xs_median_err_m", "xs_within_1cm"} <= set(row)
    assert all(v == v for v in row.values())  # no NaN
    assert row["ba_decision"] in ("accepted", "rejected", "failed") and row["ba_reason"]
    assert {"ba_obs_per_track", "pairs_100_ba", "pairs_100_dlt", "grounding_rounds"} <= set(row)
    json.dumps(rows)


def test_bench_scenes_report_na_not_zero_without_ground_truth_depth(tmp_path):
    room = box_room(3, 96, 72)
    prior = room.prior(perturb_cameras(room.cameras, 0.5, 0.02))
    write_scene(Scene(room.views, GroundTruth(torch.zeros(3, 72, 96), room.cameras), prior), tmp_path / "s1")
    row = bench_scenes(tmp_path, SfMConfig(), width=96)["s1"]
    for key in ("match_precision_2px", "match_coverage", "xs_accuracy_1cm", "prior_accuracy_1cm",
                "xs_completeness_1cm"):
        assert row[key] is None, key
    assert row["pose_auc5_ba"] is not None and row["xs_pixel_coverage"] > 0  # what needs no depth is measured


def test_a_setting_reaches_the_nested_option_it_names_with_the_fields_type():
    from ggpt.sfm.bench import with_setting
    from ggpt.sfm.pipeline import SfMConfig

    cfg = with_setting(SfMConfig(), "acceptance.veto_by_sparse=false")
    cfg = with_setting(with_setting(cfg, "learned_band_deg=3"), "learned_anchors=aliked")
    assert cfg.acceptance.veto_by_sparse is False and cfg.learned_band_deg == 3.0 and cfg.learned_anchors == "aliked"
    assert with_setting(cfg, "learned_anchors=none").learned_anchors is None
    assert with_setting(cfg, "ba.max_iterations=7").ba.max_iterations == 7
    for bad, says in (("ba.nope=1", "no field 'nope'"), ("learned_band_deg=wide", "takes a number"),
                      ("run_ba=maybe", "true or false"), ("learned_band_deg", "KEY=VALUE")):
        with pytest.raises(SystemExit, match=says):
            with_setting(cfg, bad)
