import json

import numpy as np
import pycolmap
import pytest
import torch

from ggpt.cli import main
from ggpt.io.ply import read_ply
from ggpt.io.scene import write_scene
from ggpt.sfm.synthetic import box_room, perturb_cameras
from ggpt.types import Scene


def test_ggpt_sfm_writes_ply_colmap_guidance_and_timings(tmp_path):
    room = box_room(3, 96, 72)
    scene = Scene(room.views, prior=room.prior(perturb_cameras(room.cameras, 0.5, 0.02)))
    write_scene(scene, tmp_path / "scene")
    out = tmp_path / "out"
    assert main(["sfm", str(tmp_path / "scene"), "--out", str(out), "--width", "96", "--anchors", "256",
                 "--colmap-max-points", "500"]) == 0
    summary = json.loads((out / "sfm.json").read_text())
    assert summary["num_points"] > 1000 and summary["colmap_points"] == 500
    assert {"time_match_s", "time_ba_s", "time_dlt_s"} <= set(summary)
    assert summary["time_total_s"] == summary["time_match_s"] + summary["time_sfm_s"]  # the whole stage
    # BA's decision and its reason are recorded, and ba_converged means "accepted by the held-out test"
    assert summary["ba"]["ba_decision"] in ("accepted", "rejected", "failed") and summary["ba"]["ba_reason"]
    assert summary["ba_converged"] == (summary["ba"]["ba_decision"] == "accepted" or any(
        r["ba_decision"] == "accepted" for r in summary["ba"]["grounding_rounds"]))
    ply = read_ply(out / "sfm_points.ply")
    assert len(ply["x"]) == summary["num_points"] and "red" in ply
    g = np.load(out / "guidance.npz")
    assert g["guidance"].shape == (3, 72, 96, 3) and g["guidance_mask"].any()
    assert np.isfinite(g["points"]).all()
    rec = pycolmap.Reconstruction(str(out / "sparse"))
    assert rec.num_images() == 3 and rec.num_points3D() == 500


def test_ggpt_sfm_without_prior_fails_with_a_message(tmp_path, capsys):
    room = box_room(2, 32, 24)
    write_scene(Scene(room.views), tmp_path / "scene")
    assert main(["sfm", str(tmp_path / "scene"), "--out", str(tmp_path / "out"), "--width", "32"]) == 1
    assert "prior.npz" in capsys.readouterr().err


def test_ggpt_sfm_partners_default_is_the_match_config_default(monkeypatch, tmp_path):
    """``--partners`` / ``--pair-degree`` left out mean MatchConfig's (the CLI keeps no default of its own)."""
    import ggpt.pipeline
    from ggpt.matching import MatchConfig

    seen = []

    def fake_ground(views, prior, match, config):
        seen.append((match.partners, match.pair_degree, match.dis.shift_search, match.farneback.shift_search))
        raise RuntimeError("stop after the configuration")

    monkeypatch.setattr(ggpt.pipeline, "ground", fake_ground)
    room = box_room(2, 32, 24)
    scene = Scene(room.views, prior=room.prior(room.cameras))
    write_scene(scene, tmp_path / "scene")
    d = MatchConfig()
    shift = (d.dis.shift_search, d.farneback.shift_search)
    cases = (([], (d.partners, d.pair_degree, *shift)), (["--partners", "3"], (3, d.pair_degree, *shift)),
             (["--pair-degree", "bounded"], (d.partners, "bounded", *shift)),
             (["--shift-search", "ncc"], (d.partners, d.pair_degree, "ncc", "ncc")))
    for extra, expected in cases:
        with pytest.raises(RuntimeError, match="stop after the configuration"):
            main(["sfm", str(tmp_path / "scene"), "--out", str(tmp_path / "out"), "--width", "32", *extra])
        assert seen[-1] == expected


def test_ggpt_sfm_shallow_focal_prior_reaches_the_sfm_config(monkeypatch, tmp_path):
    import ggpt.pipeline
    from ggpt.sfm import SfMConfig

    seen = []

    def fake_ground(views, prior, match, config):
        seen.append(config.shallow_focal_prior)
        raise RuntimeError("stop after the configuration")

    monkeypatch.setattr(ggpt.pipeline, "ground", fake_ground)
    room = box_room(2, 32, 24)
    write_scene(Scene(room.views, prior=room.prior(room.cameras)), tmp_path / "scene")
    for extra, expected in (([], SfMConfig().shallow_focal_prior), (["--shallow-focal-prior", "0.005"], 0.005)):
        with pytest.raises(RuntimeError, match="stop after the configuration"):
            main(["sfm", str(tmp_path / "scene"), "--out", str(tmp_path / "out"), "--width", "32", *extra])
        assert seen[-1] == expected
