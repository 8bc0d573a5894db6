"""``ggpt.reconstruct`` end to end on a tiny scene: outputs, the COLMAP model, resume, known cameras."""

import json

import numpy as np
import pycolmap
import pytest
import torch

import ggpt
from ggpt.io.ply import read_ply
from ggpt.io.prior import read_prior
from ggpt.types import ValidationError

from .conftest import WIDTH

FAST = dict(prior="file", width=WIDTH, progress=False, refine="baseline")


def test_reconstruct_writes_every_output_and_a_report(tiny_scene, tmp_path):
    out = tmp_path / "out"
    r = ggpt.reconstruct(tiny_scene, out, **FAST)
    assert isinstance(r, ggpt.reconstruct.ReconstructResult) and r.cached == []
    n, h, w = 3, 48, 64
    for name in ("ff_points", "sfm_points", "ggpt_points", "prior", "refined", "depths", "cameras", "sparse",
                 "images", "report", "metrics"):
        assert r.paths[name].exists(), name
    ff, refined = read_ply(out / "ff_points.ply"), read_ply(out / "ggpt_points.ply")
    assert len(ff["x"]) == len(refined["x"]) == n * h * w and "confidence" in refined and "red" in refined
    assert len(read_ply(out / "sfm_points.ply")["x"]) == len(r.sfm.points)
    assert torch.equal(read_prior(out / "refined.npz").points, r.reconstruction.points)
    d = np.load(out / "depths" / "000001.npy")
    assert d.shape == (h, w) and np.isfinite(d).all() and (d > 0).all() and (out / "depths" / "000001.png").exists()
    cams = json.loads((out / "cameras.json").read_text())["views"]
    assert [c["original_size"] for c in cams] == [[128, 96]] * 3
    # the refinement scores as ggpt eval scores it, and it beats nothing it should not: metrics are recorded
    from ggpt.eval.cli import evaluate_file

    assert evaluate_file(out / "refined.npz", tiny_scene)["auc10"] == pytest.approx(r.metrics["refined"]["auc10"])
    assert set(json.loads((out / "metrics.json").read_text())) == {"prior", "refined", "sparse"}
    assert all(c["registered"] for c in cams)
    html = (out / "report.html").read_text()
    assert html.count("data:image/png;base64,") >= 8 and "http://" not in html and "https://" not in html
    assert "Against ground truth" in html and "auc5" in html
    assert not list(out.glob(".*"))  # no temporary file or folder left behind


def test_sparse_model_is_at_the_original_size_and_reprojects_under_1_5_px(tiny_scene, tmp_path):
    r = ggpt.reconstruct(tiny_scene, tmp_path / "out", report=False, **FAST)
    rec = pycolmap.Reconstruction(str(tmp_path / "out" / "sparse"))
    assert rec.num_images() == 3 and rec.num_points3D() > 100
    assert {(c.width, c.height) for c in rec.cameras.values()} == {(128, 96)}
    images = {im.image_id: im for im in rec.images.values()}
    for im in images.values():
        assert (tmp_path / "out" / "images" / im.name).is_file()
    errors = []
    for pid in sorted(rec.point3D_ids())[::max(1, rec.num_points3D() // 300)]:  # ~300 tracks (slow per element)
        p = rec.points3D[pid]
        for el in p.track.elements:
            im = images[el.image_id]
            pose = im.cam_from_world() if callable(im.cam_from_world) else im.cam_from_world
            uv = rec.cameras[im.camera_id].img_from_cam(pose * p.xyz)
            errors.append(np.linalg.norm(np.asarray(uv)[:2] - im.points2D[el.point2D_idx].xy))
    assert np.median(errors) < 1.5
    # the same points by hand: ggpt's working-size cameras, pixel centre (0, 0), scaled by 2 with COLMAP's 0.5
    E, K = r.sfm.cameras.extrinsics[r.sfm.obs_view], r.sfm.cameras.intrinsics[r.sfm.obs_view]
    cam = (E[:, :3, :3] @ r.sfm.points[r.sfm.obs_point][..., None])[..., 0] + E[:, :3, 3]
    uvw = (K @ cam[..., None])[..., 0]
    pix = uvw[:, :2] / uvw[:, 2:]
    twin = ((pix + 0.5) * 2 - (r.sfm.obs_pixel + 0.5) * 2).norm(dim=-1)
    assert float(twin.median()) < 1.5


def test_killed_between_stages_and_resumed_equals_an_uninterrupted_run(tiny_scene, tmp_path, monkeypatch):
    whole = ggpt.reconstruct(tiny_scene, tmp_path / "whole", report=False, **FAST)

    from ggpt import pipeline
    from ggpt.refine import api as refine_api

    real_refine = refine_api.refine

    def killed(*args, **kwargs):
        raise KeyboardInterrupt("killed during refinement")

    monkeypatch.setattr(refine_api, "refine", killed)
    with pytest.raises(KeyboardInterrupt):
        ggpt.reconstruct(tiny_scene, tmp_path / "run", report=False, **FAST)
    cache = tmp_path / "run" / "cache"
    assert (cache / "prior.json").exists() and (cache / "grounding.json").exists()
    assert not (cache / "refinement.json").exists() and not (tmp_path / "run" / "ggpt_points.ply").exists()

    monkeypatch.setattr(refine_api, "refine", real_refine)
    monkeypatch.setattr(pipeline, "ground", lambda *a, **k: pytest.fail("grounding ran again"))
    resumed = ggpt.reconstruct(tiny_scene, tmp_path / "run", report=False, resume=True, **FAST)
    assert resumed.cached == ["prior", "grounding"]
    assert torch.equal(resumed.sfm.points, whole.sfm.points)
    assert torch.allclose(resumed.reconstruction.points, whole.reconstruction.points, atol=1e-6, rtol=0)
    assert torch.equal(resumed.reconstruction.cameras.extrinsics, whole.reconstruction.cameras.extrinsics)

    # a changed option invalidates its stage and the later ones only
    again = ggpt.reconstruct(tiny_scene, tmp_path / "run", report=False, resume=True, **{**FAST, "refine": "prior"})
    assert again.cached == ["prior", "grounding"] and again.reconstruction.method == "prior"
    monkeypatch.setattr(refine_api, "refine", lambda *a, **k: pytest.fail("refinement ran again"))
    same = ggpt.reconstruct(tiny_scene, tmp_path / "run", report=False, resume=True, **{**FAST, "refine": "prior"})
    assert same.cached == ["prior", "grounding", "refinement"]

    # the weighted baseline is an option of the refinement stage
    seen = {}

    def spy(*args, **kwargs):
        seen.update(kwargs)
        return real_refine(*args, **kwargs)

    monkeypatch.setattr(refine_api, "refine", spy)
    weighted = ggpt.reconstruct(tiny_scene, tmp_path / "run", report=False, resume=True,
                                **{**FAST, "baseline_precision": True})
    assert weighted.cached == ["prior", "grounding"] and seen["config"].precision


def test_known_poses_skip_ba_and_are_kept(tiny_scene, tmp_path):
    poses = np.load(tiny_scene / "extrinsics.npy")
    np.save(tmp_path / "poses.npy", poses)
    r = ggpt.reconstruct(tiny_scene, tmp_path / "out", report=False, poses=tmp_path / "poses.npy", **FAST)
    assert torch.allclose(r.sfm.cameras.extrinsics, torch.from_numpy(poses), atol=1e-5)
    assert torch.allclose(r.prior.cameras.extrinsics, torch.from_numpy(poses))
    assert r.sfm.ba_report.get("ba_decision") != "accepted"


def test_refine_ggpt_without_weights_fails_before_anything_is_written(tiny_scene, tmp_path, monkeypatch):
    monkeypatch.setattr("ggpt.weights.shipped_checkpoint", lambda *args, **kwargs: None)  # a version without weights
    monkeypatch.setattr("ggpt.weights.shipped_checkpoint_for", lambda *args, **kwargs: None)
    with pytest.raises(ValidationError, match="--refine ggpt needs GGPT weights"):
        ggpt.reconstruct(tiny_scene, tmp_path / "out", **{**FAST, "refine": "ggpt"})
    assert not (tmp_path / "out").exists()


def test_baseline_precision_needs_the_baseline_refiner():
    from ggpt.reconstruct.api import ReconstructConfig, check_options

    assert check_options(ReconstructConfig(refine="baseline", baseline_precision=True))[0] == "baseline"
    with pytest.raises(ValidationError, match="--baseline-precision"):
        check_options(ReconstructConfig(refine="prior", baseline_precision=True))


def test_each_ggpt_refiner_takes_the_shipped_weights_of_its_input(tmp_path, monkeypatch):
    from ggpt.reconstruct.api import ReconstructConfig, check_options

    for mode in ("prior", "baseline"):
        (tmp_path / mode).mkdir()
    monkeypatch.setattr("ggpt.weights.shipped_checkpoint_for", lambda mode, root=None: tmp_path / mode)
    assert check_options(ReconstructConfig(refine="ggpt")) == ("ggpt", tmp_path / "prior")
    assert check_options(ReconstructConfig(refine="ggpt_baseline")) == ("ggpt_baseline", tmp_path / "baseline")
    assert check_options(ReconstructConfig(refine="ggpt_baseline", checkpoint=str(tmp_path / "prior")))[1] == str(
        tmp_path / "prior")


def test_simulated_prior_needs_ground_truth_and_file_prior_needs_a_file(tmp_path):
    from .conftest import noise_image, write_png

    for i in range(2):
        write_png(tmp_path / "photos" / f"{i}.png", noise_image(64, 48, i))
    with pytest.raises(ValidationError, match="simulated.*has none"):
        ggpt.reconstruct(tmp_path / "photos", tmp_path / "out", **{**FAST, "prior": "simulated"})
    with pytest.raises(ValidationError, match="no --prior-file given and no prior.npz"):
        ggpt.reconstruct(tmp_path / "photos", tmp_path / "out", **FAST)
    assert not (tmp_path / "out").exists()


def test_a_prior_that_registers_nothing_fails_cleanly_and_keeps_earlier_outputs(tiny_scene, tmp_path, monkeypatch):
    import ggpt.prior

    out = tmp_path / "out"
    out.mkdir()
    (out / "ggpt_points.ply").write_text("earlier result")

    def registers_nothing(scene, **kwargs):
        raise ValidationError("prior 'colmap': registered 0 of 3 views (000000, 000001, 000002); try a learned backend")

    monkeypatch.setattr(ggpt.prior, "get_backend", lambda name: registers_nothing)
    with pytest.raises(ValidationError, match="registered 0 of 3 views"):
        ggpt.reconstruct(tiny_scene, out, **FAST)
    assert (out / "ggpt_points.ply").read_text() == "earlier result"
    assert not (out / "cache" / "prior.json").exists()


def test_colmap_prior_end_to_end_from_images_alone(tmp_path):
    """The weights-free default on three photos of the embedded sample (nothing that holds ground truth)."""
    import shutil

    from ggpt.commands.demo import sample_dir
    from ggpt.eval.metrics import relative_pose_errors
    from ggpt.io.scene import read_scene

    photos = tmp_path / "photos"
    photos.mkdir()
    for i in range(3):
        shutil.copy(sample_dir() / "images" / f"{i:06d}.jpg", photos)
    r = ggpt.reconstruct(photos, tmp_path / "out", width=160, progress=False, report=False, refine="baseline")
    assert r.prior.source.startswith("colmap: 3/3 views registered") and r.inputs.gt is None
    gt = read_scene(sample_dir(), target_width=160, with_prior=False).gt.subset([0, 1, 2])
    rot, _ = relative_pose_errors(r.reconstruction.cameras.extrinsics, gt.cameras.extrinsics)
    assert float(rot.max()) < 3.0
    rec = pycolmap.Reconstruction(str(tmp_path / "out" / "sparse"))
    assert {(c.width, c.height) for c in rec.cameras.values()} == {(518, 388)}


def test_known_intrinsics_are_scaled_to_the_working_size_and_kept_by_ba(tiny_scene, tmp_path):
    from ggpt.geometry.camera import scale_intrinsics

    K = np.load(tiny_scene / "intrinsics.npy")[0]  # for the stored 128 x 96 images
    np.savetxt(tmp_path / "K.txt", K)
    r = ggpt.reconstruct(tiny_scene, tmp_path / "out", report=False, intrinsics=tmp_path / "K.txt", **FAST)
    expected = scale_intrinsics(torch.from_numpy(K).float(), 0.5, 0.5).expand(3, 3, 3)
    assert torch.allclose(r.prior.cameras.intrinsics, expected, atol=1e-5)
    assert torch.allclose(r.sfm.cameras.intrinsics[:, 0, 0], expected[:, 0, 0], rtol=1e-5)
    from ggpt.reconstruct.api import sfm_config_for

    assert not sfm_config_for(r.inputs).ba.refine_focal and sfm_config_for(r.inputs).run_ba


def mark_unplaced(scene, flags) -> None:
    """Rewrite the scene's prior.npz with these ``registered`` flags."""
    from ggpt.io.prior import write_prior
    from ggpt.types import Prior

    p = read_prior(scene / "prior.npz")
    write_prior(Prior(p.points, p.conf, p.cameras, registered=torch.tensor(flags)), scene / "prior.npz")


def test_a_view_the_prior_could_not_place_is_left_out_and_named(tiny_scene, tmp_path, caplog):
    mark_unplaced(tiny_scene, [True, False, True])
    out = tmp_path / "out"
    r = ggpt.reconstruct(tiny_scene, out, **FAST)
    assert [u["name"] for u in r.unregistered] == ["000001"] and r.inputs.views.names == ["000000", "000002"]
    assert "the prior could not place 1 of 3 views; left out of the reconstruction: 000001" in caplog.text
    cams = json.loads((out / "cameras.json").read_text())["views"]
    assert [(c["name"], c["registered"]) for c in cams] == [("000000", True), ("000001", False), ("000002", True)]
    assert "world_to_camera" not in cams[1] and cams[1]["original_size"] == [128, 96]
    assert len(read_ply(out / "ggpt_points.ply")["x"]) == len(read_ply(out / "ff_points.ply")["x"]) == 2 * 48 * 64
    assert sorted(p.name for p in (out / "depths").glob("*.npy")) == ["000000.npy", "000002.npy"]
    model = pycolmap.Reconstruction(str(out / "sparse"))
    assert sorted(im.name for im in model.images.values()) == ["000000.png", "000002.png"]
    assert json.loads((out / "sfm.json").read_text())["unregistered_views"] == ["000001"]
    assert "could not place, left out of the reconstruction: 000001" in (out / "report.html").read_text()
    # scored against all three views: the missing one's pixels and pairs fail
    assert r.metrics["refined"]["auc10"] <= 100 * 2 / 3 + 1e-6 and r.metrics["refined"]["pose_auc10"] <= 100 / 3 + 1e-6
    from ggpt.eval.cli import evaluate_file

    assert evaluate_file(out / "refined.npz", tiny_scene)["missing_views"] == ["000001"]


def test_fewer_than_two_placed_views_fail_and_known_poses_place_every_view(tiny_scene, tmp_path):
    mark_unplaced(tiny_scene, [True, False, False])
    with pytest.raises(ValidationError, match=r"placed 1 of 3 views \(not placed: 000001, 000002\); a reconstruction "
                                              "needs at least 2 placed views"):
        ggpt.reconstruct(tiny_scene, tmp_path / "out", **FAST)
    assert not (tmp_path / "out" / "ggpt_points.ply").exists()
    np.save(tmp_path / "poses.npy", np.load(tiny_scene / "extrinsics.npy"))
    r = ggpt.reconstruct(tiny_scene, tmp_path / "posed", report=False, poses=tmp_path / "poses.npy", **FAST)
    assert r.unregistered == [] and len(r.inputs.views) == 3 and r.prior.registered is None
    assert all(c["registered"] for c in json.loads((tmp_path / "posed" / "cameras.json").read_text())["views"])
