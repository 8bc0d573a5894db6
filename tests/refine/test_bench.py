import json

import pytest
import torch

from ggpt.cli import main
from ggpt.io.scene import read_scene, write_scene
from ggpt.refine.bench import list_scenes, scene_sfm
from ggpt.types import Scene, Views


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory, make_gt, make_prior):
    """One 2-view scene at the working size (so read_scene keeps it) and a folder that is not a scene."""
    root = tmp_path_factory.mktemp("bench")
    gt = make_gt(n=2, h=388, w=518)
    prior = make_prior(gt, [1.0, 1.04])
    g = torch.Generator().manual_seed(0)
    views = Views(torch.rand(2, 388, 518, 3, generator=g), ["a", "b"], [(518, 388)] * 2)
    write_scene(Scene(views, gt, prior), root / "s0")
    (root / "not-a-scene").mkdir()
    return root


def test_bench_refine_writes_json_and_the_baseline_beats_the_prior(data_dir, tmp_path, capsys):
    assert [p.name for p in list_scenes(data_dir)] == ["s0"]
    out = tmp_path / "r.json"
    rc = main(["bench", "refine", "--data", str(data_dir), "--json", str(out), "--xs", "synthetic", "--no-timing"])
    assert rc == 0
    res = json.loads(out.read_text())
    assert res["num_scenes"] == 1 and res["xs_source"] == "synthetic"
    assert res["auc5_baseline"] > res["auc5_prior"] and res["auc10_baseline"] >= res["auc10_prior"]
    assert "| s0 |" in capsys.readouterr().out


def test_scene_sfm_synthetic_label(data_dir):
    sfm, source = scene_sfm(read_scene(data_dir / "s0"), "synthetic")
    assert source == "synthetic" and sfm.points.shape[0] > 0 and sfm.guidance_mask.any()
    with pytest.raises(ValueError, match="--xs"):
        scene_sfm(read_scene(data_dir / "s0"), "colmap")


def test_first_views_keeps_the_points_those_views_observe(data_dir):
    from ggpt.refine.bench import first_views

    scene = read_scene(data_dir / "s0")
    sfm, _ = scene_sfm(scene, "synthetic")
    sub_scene, sub = first_views(scene, sfm, 1)
    assert len(sub_scene) == 1 and len(sub.cameras) == 1 and sub.guidance.shape[0] == 1
    seen = torch.unique(sfm.obs_point[sfm.obs_view == 0])
    assert torch.equal(sub.points, sfm.points[seen])
    assert (sub.obs_view == 0).all() and torch.equal(sub.points[sub.obs_point], sfm.points[sfm.obs_point[sfm.obs_view == 0]])
