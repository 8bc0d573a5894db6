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
    rc = main(["bench", "refine", "--data", str(data_dir), "--json", str(out), "--xs", "synthetic", "--no-timing",
               "--no-ggpt"])
    assert rc == 0
    res = json.loads(out.read_text())
    assert res["num_scenes"] == 1 and res["xs_source"] == "synthetic"
    assert res["auc5_baseline"] > res["auc5_prior"] and res["auc10_baseline"] >= res["auc10_prior"]
    assert res["scenes_above_prior_baseline"] == 1 and "ggpt" not in "".join(k for k in res if k.startswith("scenes_"))
    printed = capsys.readouterr().out
    assert "| s0 |" in printed and "scenes above the prior (AUC@5): baseline 1/1" in printed
    assert res["baseline_precision"] is False
    rc = main(["bench", "refine", "--data", str(data_dir), "--json", str(out), "--xs", "synthetic", "--no-timing",
               "--no-ggpt", "--baseline-precision"])
    weighted = json.loads(out.read_text())
    assert rc == 0 and weighted["baseline_precision"] is True
    assert weighted["auc5_baseline"] > weighted["auc5_prior"]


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


@pytest.fixture(scope="module")
def untrained_checkpoint(tmp_path_factory):
    from ggpt.model.checkpoint import save_checkpoint
    from ggpt.model.ggpt_net import GGPTNet

    torch.manual_seed(0)
    return save_checkpoint(GGPTNet("tiny"), tmp_path_factory.mktemp("ckpt") / "tiny")


def test_bench_refine_ggpt_keys_untrained_network_equals_its_input(data_dir, tmp_path, untrained_checkpoint):
    """The zero last layer returns the input: GGPT on the baseline scores exactly the baseline, GGPT on
    the prior scores the aligned prior (the prior's AUC up to the evaluation's own alignment)."""
    out = tmp_path / "r.json"
    ck = str(untrained_checkpoint)
    rc = main(["bench", "refine", "--data", str(data_dir), "--json", str(out), "--xs", "synthetic", "--no-timing",
               "--checkpoint", ck, "--checkpoint-baseline", ck, "--dense-stride", "12", "--max-guidance", "5000"])
    assert rc == 0
    res = json.loads(out.read_text())
    row = res["scenes"][0]
    for k in ("auc5_ggpt", "auc10_ggpt", "auc5_ggpt_baseline", "auc10_ggpt_baseline"):
        assert k in row and k in res  # per scene and in the mean row
    # an untrained network returns its input (up to the chunks' float round trip)
    assert row["auc5_ggpt_baseline"] == pytest.approx(row["auc5_baseline"], abs=1e-3)
    assert row["auc10_ggpt_baseline"] == pytest.approx(row["auc10_baseline"], abs=1e-3)
    assert abs(row["auc5_ggpt"] - row["auc5_prior"]) < 1.0
    assert res["checkpoint"] == ck and res["checkpoint_baseline"] == ck
    assert res["scenes_above_prior_ggpt_baseline"] == int(row["auc5_ggpt_baseline"] > row["auc5_prior"])
    assert res["scenes_above_prior_ggpt"] == int(row["auc5_ggpt"] > row["auc5_prior"])


def test_bench_refine_prior_profile_and_xs_cache(data_dir, tmp_path, monkeypatch, make_gt, make_prior):
    import ggpt.refine.bench as bench
    from ggpt.io.prior import write_prior

    scene = read_scene(data_dir / "s0")
    write_prior(make_prior(scene.gt, [1.0, 0.9]), data_dir / "s0" / "prior_pi3.npz")
    calls = []

    def fake_sfm(sc, source):  # stands in for the real SfM stage (too slow for a test)
        calls.append(sc.prior.points.sum())
        return bench.synthetic_sfm(sc.gt, sc.prior, sc.views, bench.SyntheticSfMConfig()), "sfm"

    monkeypatch.setattr(bench, "scene_sfm", fake_sfm)
    cache = tmp_path / "cache"
    args = ["bench", "refine", "--data", str(data_dir), "--xs", "sfm", "--no-timing", "--no-ggpt",
            "--prior-profile", "pi3", "--xs-cache", str(cache)]
    assert main(args + ["--json", str(tmp_path / "a.json")]) == 0
    assert main(args + ["--json", str(tmp_path / "b.json")]) == 0
    assert len(calls) == 1  # the second run read the cached X_s
    from ggpt.io.prior import read_prior
    assert torch.isclose(calls[0], read_prior(data_dir / "s0" / "prior_pi3.npz").points.sum())
    assert list(cache.rglob("xs_pi3.pt"))
    a, b = (json.loads((tmp_path / f).read_text()) for f in ("a.json", "b.json"))
    assert a["prior_profile"] == "pi3" and a["auc5_baseline"] == b["auc5_baseline"] and b["sfm_time_s"] == 0.0
    assert "auc5_ggpt" not in a
    with pytest.raises(SystemExit):
        main(["bench", "refine", "--data", str(data_dir), "--json", str(tmp_path / "c.json"), "--prior-profile"])
    assert main(["bench", "refine", "--data", str(data_dir), "--json", str(tmp_path / "c.json"), "--no-timing",
                 "--prior-profile", "nope"]) == 1
