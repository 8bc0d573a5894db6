"""A rendered sequence written as a scene folder and read back through ggpt.io."""

import torch

from ggpt.io.prior import read_prior
from ggpt.io.scene import read_scene
from ggpt.synth.generate import hash_seed, is_done, prior_filename, render_sequence, write_sequence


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
