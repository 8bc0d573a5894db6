"""The gallery page is drawn from real renders and error maps."""

import torch
from PIL import Image

from ggpt.synth.gallery import error_map, gallery
from ggpt.synth.generate import render_sequence


def test_gallery_writes_png(tmp_path):
    seq = render_sequence("indoor", 2, seed=4, width=64, height=48, profiles=("vggt",))
    err = error_map(seq.priors["vggt"], seq.scene.gt)
    assert err.shape == (2, 48, 64) and torch.isfinite(err[seq.scene.gt.valid]).all()
    assert err[seq.scene.gt.valid].median() > 0.001
    out = gallery([("indoor", seq.scene.views, seq.scene.gt, seq.priors["vggt"])], tmp_path / "g.png", views_per_row=2)
    with Image.open(out) as im:
        assert im.size[0] > 100 and im.size[1] > 100
