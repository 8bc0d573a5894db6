"""The whole chain on the embedded sample scene, at half width so it runs in seconds."""

import pytest
import torch

from ggpt.commands.demo import sample_dir
from ggpt.eval.metrics import evaluate_points
from ggpt.io.ply import read_ply
from ggpt.io.scene import read_scene, resize_scene
from ggpt.pipeline import PipelineConfig, reconstruct, write_outputs


def test_pipeline_on_the_sample_improves_the_prior_and_writes_outputs(tmp_path):
    scene = resize_scene(read_scene(sample_dir()), 259)
    result = reconstruct(scene.views, scene.prior, PipelineConfig(refine="baseline"))
    rec = result.reconstruction
    assert rec.points.shape == scene.prior.points.shape and torch.isfinite(rec.points).all()
    assert len(result.sfm.points) > 1000
    before = evaluate_points(scene.prior.points, scene.gt, scene.prior.cameras)
    after = evaluate_points(rec.points, scene.gt, rec.cameras)
    assert after["auc10"] > before["auc10"]
    assert after["pose_auc5"] > before["pose_auc5"]
    paths = write_outputs(result, scene.views, tmp_path)
    assert len(read_ply(paths["dense"])["x"]) == rec.points[..., 0].numel()
    assert (paths["colmap"] / "images.bin").exists()


def test_grounding_records_its_rounds_and_ba_decision():
    from ggpt.pipeline import ground

    scene = resize_scene(read_scene(sample_dir()), 259)
    g = ground(scene.views, scene.prior)
    assert 1 <= len(g.rounds) <= 2 and g.timings["grounding_rounds"] == len(g.rounds)
    assert g.sfm.ba_report["grounding_rounds"] == g.rounds
    assert g.sfm.ba_converged == any(r["ba_decision"] == "accepted" for r in g.rounds)
    assert all(r["ba_reason"] for r in g.rounds)


def test_a_round_with_enough_xs_coverage_is_the_last():
    from ggpt.pipeline import GroundingConfig, ground

    scene = resize_scene(read_scene(sample_dir()), 259)
    eager = ground(scene.views, scene.prior, config=GroundingConfig(rematch_px=0.0, rematch_max_coverage=100.0))
    first = eager.rounds[0]
    assert first["ba_decision"] == "accepted" and 0 < first["xs_pixel_coverage"] < 100
    assert len(eager.rounds) == 2  # accepted, and any coverage is "too little": a second round
    once = ground(scene.views, scene.prior,
                  config=GroundingConfig(rematch_px=0.0, rematch_max_coverage=first["xs_pixel_coverage"] - 1e-3))
    assert len(once.rounds) == 1 and once.rounds[0]["xs_pixel_coverage"] == first["xs_pixel_coverage"]


@pytest.mark.parametrize("check, reverted", [("trust_region", True), ("heldout_gain", False)])
def test_a_later_round_that_contradicts_the_first_keeps_the_priors_cameras(monkeypatch, check, reverted):
    import ggpt.pipeline as pl

    scene = resize_scene(read_scene(sample_dir()), 259)
    real = pl.run_sfm

    def second_round_rejected(views, prior, matches, config=None, origin=None):
        if origin is None:
            return real(views, prior, matches, config or pl.SfMConfig())
        # a later round: its BA rejected by ``check``, its start's cameras kept
        res = real(views, prior, matches, pl.replace(config or pl.SfMConfig(), run_ba=False))
        res.ba_report = {**res.ba_report, "ba_decision": "rejected", "ba_failed_check": check,
                         "ba_reason": f"rejected by {check}"}
        res.ba_converged = False
        return res

    monkeypatch.setattr(pl, "run_sfm", second_round_rejected)
    g = pl.ground(scene.views, scene.prior, config=pl.GroundingConfig(rematch_px=0.0, rematch_max_coverage=100.0))
    assert len(g.rounds) == 2 and g.rounds[0]["ba_decision"] == "accepted"
    at_prior = torch.allclose(g.sfm.cameras.extrinsics, scene.prior.cameras.extrinsics)
    assert at_prior == reverted and g.sfm.ba_converged == (not reverted)
    assert g.sfm.ba_report.get("ba_contradicted", False) == reverted
    if reverted:
        assert "contradicts round 1" in g.sfm.ba_report["ba_reason"] and len(g.sfm.points) > 1000


def test_grounded_start_is_on_bas_cameras_and_closer_to_the_truth():
    from ggpt.pipeline import grounded_start
    from ggpt.sfm.pipeline import run_sfm
    from ggpt.sfm.synthetic import box_room, perturb_cameras

    from ggpt.types import Prior

    room = box_room(4, 64, 48, noise_px=0.2)
    # a smooth error the refinement under X_s can remove: each view's depth off by its own scale
    c = room.cameras.centers[:, None, None]
    scale = torch.tensor([1.0, 1.04, 0.95, 1.08])[:, None, None, None]
    prior = Prior(c + scale * (room.points - c), torch.ones(4, 48, 64),
                  perturb_cameras(room.cameras, rot_deg=1.0, trans=0.05))
    sfm = run_sfm(room.views, prior, room.matches)
    assert sfm.ba_converged
    start = grounded_start(prior, sfm)
    assert start.cameras is sfm.cameras and start.points.shape == prior.points.shape
    from ggpt.geometry import apply_sim3, umeyama

    def err(points):  # gauge-free: after the best similarity onto the truth
        p, t = points.reshape(-1, 3), room.points.reshape(-1, 3)
        return (apply_sim3(umeyama(p, t), p) - t).norm(dim=-1).median()

    assert err(start.points) < 0.5 * err(prior.points)


def test_demo_is_reconstruct_on_the_sample_and_prints_the_metrics_table(tmp_path, capsys):
    import json

    from ggpt.cli import main

    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--width", "128", "--quiet"]) == 0
    for name in ("ggpt_points.ply", "cameras.json", "report.html", "metrics.json", "sfm.json", "depths", "sparse"):
        assert (out / name).exists(), name
    assert not (out / "dense.ply").exists() and not (out / "guidance.npz").exists()
    text = capsys.readouterr().out
    assert "| stage | auc5 | auc10 | depth_rel | depth_inlier_1.03 | pose_auc1 | pose_auc5 |" in text
    metrics = json.loads((out / "metrics.json").read_text())
    assert f"| refined (baseline) | {metrics['refined']['auc5']:.2f} |" in text
    assert metrics["refined"]["auc5"] > metrics["prior"]["auc5"] and "accuracy_1cm" in metrics["sparse"]


def test_demo_refuses_ggpt_without_weights_before_running_a_stage(tmp_path, capsys, monkeypatch):
    from ggpt.cli import main

    monkeypatch.setattr("ggpt.weights.shipped_checkpoint", lambda *args, **kwargs: None)  # a version without weights
    monkeypatch.setattr("ggpt.weights.shipped_checkpoint_for", lambda *args, **kwargs: None)

    assert main(["demo", "--refine", "ggpt", "--out", str(tmp_path / "out")]) == 1
    err = capsys.readouterr().err
    assert "--checkpoint" in err and "Traceback" not in err
    assert not (tmp_path / "out").exists()
