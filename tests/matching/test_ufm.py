import sys
import types
from types import SimpleNamespace

import pytest
import torch

from ggpt.matching import MatchConfig, build_matcher

H, W = 40, 56


@pytest.fixture
def fake_ufm(monkeypatch):
    loaded = []

    class _Model:
        def __init__(self, name):
            self.name = name

        @classmethod
        def from_pretrained(cls, name):
            loaded.append(cls(name))
            return loaded[-1]

        def to(self, device):
            return self

        def eval(self):
            return self

        def predict_correspondences_batched(self, source_image, target_image):
            assert source_image.dtype == torch.uint8 and source_image.shape == (H, W, 3)
            flow = torch.zeros(1, 2, H, W)
            flow[:, 0], flow[:, 1] = 1.5, -0.5
            return SimpleNamespace(flow=SimpleNamespace(flow_output=flow),
                                   covisibility=SimpleNamespace(mask=torch.full((1, H, W), 0.9)))

    class UniFlowMatchConfidence(_Model):
        pass

    class UniFlowMatchClassificationRefinement(_Model):
        pass

    pkg, models, ufm = (types.ModuleType(n) for n in ("uniflowmatch", "uniflowmatch.models", "uniflowmatch.models.ufm"))
    ufm.UniFlowMatchConfidence = UniFlowMatchConfidence
    ufm.UniFlowMatchClassificationRefinement = UniFlowMatchClassificationRefinement
    models.ufm, pkg.models = ufm, models
    for mod in (pkg, models, ufm):
        monkeypatch.setitem(sys.modules, mod.__name__, mod)
    return loaded


def test_ufm_adapter_adds_flow_to_the_pixel_grid(fake_ufm):
    out = build_matcher("ufm", MatchConfig()).match(torch.rand(H, W, 3), torch.rand(H, W, 3))
    assert type(fake_ufm[0]).__name__ == "UniFlowMatchClassificationRefinement"
    assert fake_ufm[0].name == "infinity1096/UFM-Refine"
    assert torch.allclose(out.warp[5, 7], torch.tensor([8.5, 4.5]))
    assert torch.allclose(out.certainty, torch.full((H, W), 0.9))


def test_ufm_base_model_by_name(fake_ufm):
    build_matcher("ufm", MatchConfig(ufm_model="infinity1096/UFM-Base"))
    assert type(fake_ufm[0]).__name__ == "UniFlowMatchConfidence"


def test_ufm_missing_package(monkeypatch):
    monkeypatch.setitem(sys.modules, "uniflowmatch", None)
    with pytest.raises(ImportError, match="uniflowmatch"):
        build_matcher("ufm", MatchConfig())
