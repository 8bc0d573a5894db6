"""The whole chain on the embedded sample scene, at half width so it runs in seconds."""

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


def test_reposed_prior_puts_each_views_depth_map_on_the_new_cameras():
    from ggpt.geometry.camera import depth_to_world, transform_points
    from ggpt.pipeline import reposed
    from ggpt.sfm.synthetic import box_room, perturb_cameras
    from ggpt.types import Prior

    room = box_room(3, 32, 24)
    n = len(room.cameras)
    depth = transform_points(room.cameras.extrinsics, room.points.reshape(n, -1, 3))[..., 2].reshape(n, 24, 32)
    wrong = perturb_cameras(room.cameras, rot_deg=2.0, trans=0.1)
    prior = Prior(depth_to_world(depth, wrong.extrinsics, wrong.intrinsics), torch.ones(n, 24, 32), wrong)
    assert torch.allclose(reposed(prior, prior.cameras).points, prior.points, atol=1e-4)
    moved = reposed(prior, room.cameras)  # the right depth on the right cameras: the exact points
    assert moved.cameras is room.cameras
    assert (moved.points - room.points).norm(dim=-1).max() < 1e-3


def test_grounding_records_its_rounds_and_ba_decision():
    from ggpt.pipeline import ground

    scene = resize_scene(read_scene(sample_dir()), 259)
    g = ground(scene.views, scene.prior)
    assert 1 <= len(g.rounds) <= 2 and g.timings["grounding_rounds"] == len(g.rounds)
    assert g.sfm.ba_report["grounding_rounds"] == g.rounds
    assert g.sfm.ba_converged == any(r["ba_decision"] == "accepted" for r in g.rounds)
    assert all(r["ba_reason"] for r in g.rounds)
