import numpy as np
import pytest
import torch

from ggpt.io.prior import read_prior, write_prior
from ggpt.io.scene import read_scene, write_scene
from ggpt.types import Cameras, GroundTruth, Prior, Scene, ValidationError, Views

N, H, W = 5, 12, 16


def scene(n=N) -> Scene:
    E = torch.eye(4).repeat(n, 1, 1)
    E[:, 0, 3] = torch.arange(n).float()
    K = torch.tensor([[20.0, 0, 7.5], [0, 20, 5.5], [0, 0, 1]]).repeat(n, 1, 1)
    cams = Cameras(E, K, W, H)
    views = Views(torch.rand(n, H, W, 3), [f"{i:06d}" for i in range(n)], [(W, H)] * n)
    gt = GroundTruth(torch.rand(n, H, W) + 1, cams)
    prior = Prior(gt.points() * 0.5, torch.rand(n, H, W) + 1, cams)
    return Scene(views, gt, prior)


def test_write_read_roundtrip(tmp_path):
    s = scene()
    root = write_scene(s, tmp_path / "s")
    r = read_scene(root, target_width=W)
    assert torch.allclose(r.views.images, s.views.images, atol=1 / 255)
    assert torch.allclose(r.gt.depths, s.gt.depths)
    assert torch.allclose(r.gt.cameras.intrinsics, s.gt.cameras.intrinsics)
    assert torch.allclose(r.prior.points, s.prior.points)


def test_reading_at_another_width_scales_intrinsics_and_depth(tmp_path):
    root = write_scene(scene(), tmp_path / "s")
    r = read_scene(root, target_width=2 * W, with_prior=False)
    assert r.views.width == 2 * W and r.gt.depths.shape == (N, 2 * H, 2 * W)
    assert r.gt.cameras.intrinsics[0, 0, 0] == pytest.approx(40.0)
    assert r.gt.cameras.intrinsics[0, 0, 2] == pytest.approx((7.5 + 0.5) * 2 - 0.5)
    assert r.views.original_sizes[0] == (W, H)


def test_mismatched_counts(tmp_path):
    root = write_scene(scene(), tmp_path / "s")
    ext = np.load(root / "extrinsics.npy")
    np.save(root / "extrinsics.npy", ext[:4])
    with pytest.raises(ValidationError, match=r"extrinsics.npy: 4 extrinsics but 5 images"):
        read_scene(root, target_width=W)


def test_wrong_array_shape(tmp_path):
    root = write_scene(scene(), tmp_path / "s")
    np.save(root / "intrinsics.npy", np.zeros((5, 3, 4), np.float32))
    with pytest.raises(ValidationError, match=r"intrinsics.npy: shape \(5, 3, 4\); expected \(N, 3, 3\)"):
        read_scene(root, target_width=W)
    root = write_scene(scene(), tmp_path / "t")
    np.save(root / "depths" / "000002.npy", np.zeros((H, W, 2), np.float32))
    with pytest.raises(ValidationError, match=r"000002.npy: shape .*expected \(H, W\)"):
        read_scene(root, target_width=W)


def test_missing_and_corrupt_image(tmp_path):
    root = write_scene(scene(), tmp_path / "s")
    (root / "images" / "000003.png").unlink()
    with pytest.raises(ValidationError, match=r"000003.npy has no image"):
        read_scene(root, target_width=W)
    root = write_scene(scene(), tmp_path / "t")
    (root / "images" / "000001.png").write_bytes(b"\x89PNG broken")
    with pytest.raises(ValidationError, match=r"000001.png: cannot be decoded"):
        read_scene(root, target_width=W)


def test_nan_in_prior(tmp_path):
    s = scene()
    root = write_scene(s, tmp_path / "s")
    with np.load(root / "prior.npz") as d:
        arrays = dict(d)
    arrays["points"][1, 2, 3, 0] = np.nan
    np.savez(root / "prior.npz", **arrays)
    with pytest.raises(ValidationError, match=r"points in prior .*prior.npz: 1 non-finite"):
        read_scene(root, target_width=W)


def test_prior_missing_key_and_bad_shape(tmp_path):
    np.savez(tmp_path / "p.npz", points=np.zeros((2, 4, 4, 3), np.float32))
    with pytest.raises(ValidationError, match=r"p.npz: missing keys \['conf', 'extrinsics', 'intrinsics'\]"):
        read_prior(tmp_path / "p.npz")
    np.savez(tmp_path / "q.npz", points=np.zeros((2, 4, 4), np.float32), conf=np.ones((2, 4, 4), np.float32),
             extrinsics=np.tile(np.eye(4, dtype=np.float32), (2, 1, 1)),
             intrinsics=np.tile(np.eye(3, dtype=np.float32), (2, 1, 1)))
    with pytest.raises(ValidationError, match=r"q.npz: 'points' has shape \(2, 4, 4\); expected \(N, H, W, 3\)"):
        read_prior(tmp_path / "q.npz")


def test_prior_roundtrip(tmp_path):
    p = scene().prior
    write_prior(p, tmp_path / "p.npz")
    q = read_prior(tmp_path / "p.npz")
    assert torch.equal(q.points, p.points) and torch.equal(q.cameras.extrinsics, p.cameras.extrinsics)
