"""A rendered sequence written as a scene folder and read back through ggpt.io."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from ggpt.io.prior import read_prior
from ggpt.io.scene import read_scene
from ggpt.synth.generate import CAPTURES, hash_seed, is_done, prior_filename, render_sequence, write_sequence


def test_sequence_round_trips_through_scene_folder(tmp_path):
    seq = render_sequence("indoor", 3, seed=1, width=64, height=48, profiles=("vggt", "pi3"))
    again = render_sequence("indoor", 3, seed=1, width=64, height=48, profiles=("vggt",))
    torch.testing.assert_close(seq.scene.views.images, again.scene.views.images)  # deterministic
    assert seq.scene.prior is seq.priors["vggt"]
    root = write_sequence(seq, tmp_path / "s")
    assert is_done(root) and (root / "prior.npz").exists() and (root / prior_filename("pi3")).exists()
    scene = read_scene(root, target_width=64)
    assert len(scene) == 3 and scene.views.height == 48
    torch.testing.assert_close(scene.gt.depths, seq.scene.gt.depths)
    torch.testing.assert_close(scene.gt.cameras.intrinsics, seq.scene.gt.cameras.intrinsics)
    assert (scene.views.images - seq.scene.views.images).abs().max() <= 1 / 255 + 1e-6
    pi3 = read_prior(root / "prior_pi3.npz")
    torch.testing.assert_close(pi3.points, seq.priors["pi3"].points)


def test_hash_seed_is_stable():
    assert hash_seed("bench", "indoor", 8, 0) == hash_seed("bench", "indoor", 8, 0)
    assert hash_seed("bench", "indoor", 8, 0) != hash_seed("bench", "indoor", 8, 1)
    assert hash_seed("a") == 3904355907 & 0x7FFFFFFF


# Recorded with the code before the ring and realistic families (commit 7d11332): camera centres (3 views),
# focal, image mean, depth mean, vggt prior point mean of a 3-view 48 x 36 sequence. Any change of the old
# families' random draws (order or number) moves the cameras by centimetres to metres.
PINNED = {
    "indoor": (11, [3.94256, 2.46944, 1.65904, 3.74759, 3.01568, 1.74153, 4.24229, 2.75635, 1.67639], 35.92031,
               0.500711, 4.409084, 0.1166966),
    "outdoor": (12, [-12.72027, 1.62110, 1.54589, -11.89982, 0.78125, 2.0, -12.72705, 1.14139, 2.0], 41.98471,
                0.531220, 14.438519, 0.4549086),
    "object": (13, [-1.30744, 1.01896, 1.55688, -0.59554, 1.38742, 1.13945, -1.40885, -0.63691, 0.51686], 44.19782,
               0.493828, 0.2823033, -3.755165),
}


@pytest.mark.parametrize("family", list(PINNED))
def test_original_families_render_as_before(family):
    seed, centers, focal, image_mean, depth_mean, prior_mean = PINNED[family]
    seq = render_sequence(family, 3, seed, width=48, height=36, profiles=("vggt",))
    s = seq.scene
    np.testing.assert_allclose(s.gt.cameras.centers.numpy().ravel(), centers, atol=2e-5)
    assert s.gt.cameras.intrinsics[0, 0, 0].item() == pytest.approx(focal, abs=1e-4)
    assert s.views.images.mean().item() == pytest.approx(image_mean, abs=1e-5)
    assert s.gt.depths.mean().item() == pytest.approx(depth_mean, rel=1e-5)
    assert seq.priors["vggt"].points.mean().item() == pytest.approx(prior_mean, rel=1e-4, abs=1e-5)


@pytest.mark.parametrize("world", ["indoor", "object"])
def test_realistic_views_differ_photometrically_but_not_geometrically(world):
    kw = dict(width=64, height=48, profiles=("vggt",), world=world)
    real = render_sequence("realistic", 3, 5, **kw)
    clean = render_sequence("realistic", 3, 5, capture=replace(CAPTURES["realistic"], photometric=None), **kw)
    torch.testing.assert_close(real.scene.gt.depths, clean.scene.gt.depths, rtol=0, atol=0)
    torch.testing.assert_close(real.scene.gt.cameras.extrinsics, clean.scene.gt.cameras.extrinsics, rtol=0, atol=0)
    torch.testing.assert_close(real.scene.gt.cameras.intrinsics, clean.scene.gt.cameras.intrinsics, rtol=0, atol=0)
    diff = (real.scene.views.images - clean.scene.views.images).abs().mean((1, 2, 3))
    assert (diff > 0.01).all()
    fov = 2 * torch.rad2deg(torch.atan(32 / real.scene.gt.cameras.intrinsics[:, 0, 0]))
    assert ((fov >= 15) & (fov <= 90)).all()


def test_realistic_draws_indoor_and_object_worlds_only():
    with pytest.raises(ValueError, match="outdoor"):
        render_sequence("realistic", 3, 5, width=32, height=24, world="outdoor")
    with pytest.raises(ValueError, match="unknown benchmark family"):
        render_sequence("street", 3, 5, width=32, height=24)
