import pytest
import torch

from ggpt.model.checkpoint import save_checkpoint
from ggpt.model.ggpt_net import GGPTNet
from ggpt.refine.api import refine
from ggpt.refine.ggpt_refiner import GGPTRefineConfig
from ggpt.refine.patches import PatchConfig


def test_every_method_returns_a_reconstruction_in_the_sfm_frame(toy, tmp_path):
    gt, prior, sfm = toy
    truth = gt.points()
    rec = refine(prior, sfm, "prior")
    assert rec.method == "prior" and (rec.points - truth).norm(dim=-1).mean() > 1e-3
    assert (refine(prior, sfm, "baseline").points - truth).abs().max() < 1e-4
    ckpt = save_checkpoint(GGPTNet("tiny"), tmp_path / "ckpt")
    cfg = GGPTRefineConfig(patches=PatchConfig(min_guidance=50, half_width_frac=1.0))  # one chunk: fast
    out = refine(prior, sfm, "ggpt", checkpoint=ckpt, config=cfg)
    assert out.method == "ggpt" and out.points.shape == prior.points.shape
    # an untrained GGPTNet starts as the identity (zero last layer): the aligned prior comes back
    assert torch.allclose(out.points, rec.points, atol=1e-4)
    # ... and on the baseline input the baseline's output (exact here: the toy's links are the truth)
    res = refine(prior, sfm, "ggpt_baseline", checkpoint=ckpt, config=cfg)
    assert res.method == "ggpt_baseline" and (res.points - truth).abs().max() < 1e-4


def test_bad_arguments_fail_early(toy):
    gt, prior, sfm = toy
    with pytest.raises(ValueError, match="unknown method"):
        refine(prior, sfm, "magic")
    with pytest.raises(ValueError, match="needs a checkpoint"):
        refine(prior, sfm, "ggpt")
    with pytest.raises(TypeError, match="BaselineConfig"):
        refine(prior, sfm, "baseline", config=GGPTRefineConfig())
