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
