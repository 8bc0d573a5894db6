import json

import numpy as np
import pytest
import torch

from ggpt.cli import main
from ggpt.io.prior import write_prior
from ggpt.io.scene import write_scene
from ggpt.types import Cameras, GroundTruth, Prior, Scene, Views


def make_scene(tmp_path, n=3, h=20, w=24):
    E = torch.eye(4).repeat(n, 1, 1)
    E[:, 0, 3] = torch.arange(n) * 0.3
    K = torch.tensor([[30.0, 0, 11.5], [0, 30, 9.5], [0, 0, 1]]).repeat(n, 1, 1)
    cams = Cameras(E, K, w, h)
    gt = GroundTruth(torch.rand(n, h, w) + 1, cams)
    views = Views(torch.rand(n, h, w, 3), [f"{i:06d}" for i in range(n)], [(w, h)] * n)
    root = write_scene(Scene(views, gt), tmp_path / "scene")
    return root, gt


def test_eval_cli_writes_json_with_the_documented_keys(tmp_path, capsys):
    root, gt = make_scene(tmp_path)
    pts = gt.points() * 2.0 + 1.0
    cams = Cameras(gt.cameras.extrinsics.clone(), gt.cameras.intrinsics, 24, 20)
    cams.extrinsics[:, :3, 3] = cams.extrinsics[:, :3, 3] * 2.0 - cams.extrinsics[:, :3, :3] @ torch.ones(3)
    write_prior(Prior(pts, torch.ones(3, 20, 24), cams), tmp_path / "pred.npz")
    rc = main(["eval", str(tmp_path / "pred.npz"), str(root), "--json", str(tmp_path / "m.json")])
    assert rc == 0
    m = json.loads((tmp_path / "m.json").read_text())
    assert list(m) == ["auc5", "auc10", "depth_rel", "depth_inlier_1.01", "depth_inlier_1.03", "pose_auc1",
                       "pose_auc5", "pose_auc10"]
    assert m["auc5"] > 99.9 and m["pose_auc1"] > 99.9 and m["depth_inlier_1.01"] > 99.9
    assert "| auc5 |" in capsys.readouterr().out.replace("prediction | ", "")


def test_eval_cli_point_map_npy_and_bad_shape(tmp_path, capsys):
    root, gt = make_scene(tmp_path)
    np.save(tmp_path / "pts.npy", gt.points().numpy())
    assert main(["eval", str(tmp_path / "pts.npy"), str(root), "--json", str(tmp_path / "m.json")]) == 0
    m = json.loads((tmp_path / "m.json").read_text())
    assert m["auc10"] > 99.9 and m["pose_auc5"] is None
    np.save(tmp_path / "bad.npy", gt.points().numpy()[:, :10])
    assert main(["eval", str(tmp_path / "bad.npy"), str(root)]) == 1
    err = capsys.readouterr().err
    assert "bad.npy" in err and "expected (3, 20, 24)" in err


def test_eval_cli_on_a_scene_with_cameras_only_scores_the_poses(tmp_path, capsys):
    import shutil

    root, gt = make_scene(tmp_path)
    shutil.rmtree(root / "depths")
    write_prior(Prior(torch.rand(3, 20, 24, 3), torch.ones(3, 20, 24), gt.cameras), root / "prior.npz")
    rc = main(["eval", str(root / "prior.npz"), str(root), "--json", str(tmp_path / "m.json")])
    assert rc == 0
    m = json.loads((tmp_path / "m.json").read_text())
    assert m["pose_auc5"] == 100.0 and m["auc5"] is None and m["depth_rel"] is None
    out = capsys.readouterr().out
    assert "| n/a | n/a | n/a |" in out and "point and depth metrics n/a" in out


def test_eval_cli_matches_views_by_name_and_a_missing_view_is_a_miss(tmp_path, capsys):
    root, gt = make_scene(tmp_path, n=4)
    pts = gt.points()
    whole = Prior(pts, torch.ones(4, 20, 24), gt.cameras)
    write_prior(whole, tmp_path / "whole.npz")
    # views 3, 0, 2 in another order, named: view 1 is left out
    order = [3, 0, 2]
    write_prior(whole.subset(order), tmp_path / "part.npz", names=[f"{i:06d}" for i in order])
    for name in ("whole", "part"):
        assert main(["eval", str(tmp_path / f"{name}.npz"), str(root), "--json", str(tmp_path / f"{name}.json")]) == 0
    a, b = (json.loads((tmp_path / f"{name}.json").read_text()) for name in ("whole", "part"))
    assert a["auc5"] == pytest.approx(100) and a["pose_auc5"] == pytest.approx(100)
    assert b["auc5"] == pytest.approx(75, abs=1e-3) and b["pose_auc5"] == pytest.approx(50)  # 3 of 6 pairs
    assert "1 ground-truth view(s) missing from the prediction, scored as failures: 000001" in capsys.readouterr().out
    # a view the prediction marks as not placed is missing too
    reg = Prior(pts, torch.ones(4, 20, 24), gt.cameras, registered=torch.tensor([True, False, True, True]))
    write_prior(reg, tmp_path / "reg.npz")
    assert main(["eval", str(tmp_path / "reg.npz"), str(root), "--json", str(tmp_path / "reg.json")]) == 0
    assert json.loads((tmp_path / "reg.json").read_text()) == b


def test_eval_cli_names_a_view_the_scene_does_not_have(tmp_path, capsys):
    root, gt = make_scene(tmp_path)
    write_prior(Prior(gt.points(), torch.ones(3, 20, 24), gt.cameras), tmp_path / "p.npz",
                names=["000000", "000001", "elsewhere"])
    assert main(["eval", str(tmp_path / "p.npz"), str(root)]) == 1
    err = capsys.readouterr().err
    assert f"prediction {tmp_path / 'p.npz'}: view 'elsewhere' (1 unknown) is not an image of the scene" in err
