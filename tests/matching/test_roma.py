import sys
import types

import numpy as np
import pytest
import torch
from PIL import Image

from ggpt.matching import MatchConfig, build_matcher

H, W = 48, 64
SHIFT = (3.0, -2.0)  # pixel u of view i is at u + SHIFT in view k (working pixels)


def _normalized_grid(h, w):
    """(h, w, 2) pixel-area normalised coordinates of an h x w grid's pixel centres."""
    ys, xs = torch.meshgrid(torch.arange(h, dtype=torch.float32), torch.arange(w, dtype=torch.float32), indexing="ij")
    return torch.stack([(xs + 0.5) / w * 2 - 1, (ys + 0.5) / h * 2 - 1], dim=-1)


def _shifted(h, w):
    """The fake matchers' answer at their own resolution h x w: B's normalised coordinates."""
    grid = _normalized_grid(h, w)
    return grid, grid + torch.tensor([2 * SHIFT[0] / W, 2 * SHIFT[1] / H])


def _expected():
    ys, xs = torch.meshgrid(torch.arange(H, dtype=torch.float32), torch.arange(W, dtype=torch.float32), indexing="ij")
    return torch.stack([xs + SHIFT[0], ys + SHIFT[1]], dim=-1)


class _FakeRoMa:
    symmetric = True

    def __init__(self, device, upsample_res):
        self.device, self.res = device, upsample_res
        self.calls = []

    def match(self, im_a, im_b, device=None):
        assert isinstance(im_a, Image.Image) and im_a.size == (W, H)
        assert not self.symmetric, "the adapter must ask for one direction"
        h, w = 30, 40  # RoMa answers at its own resolution
        a, b = _shifted(h, w)
        return torch.cat([a, b], dim=-1), torch.full((h, w), 0.8)


@pytest.fixture
def fake_romatch(monkeypatch):
    mod = types.ModuleType("romatch")
    built = []

    def roma_outdoor(device="cpu", upsample_res=None):
        built.append(_FakeRoMa(device, upsample_res))
        return built[-1]

    mod.roma_outdoor = roma_outdoor
    monkeypatch.setitem(sys.modules, "romatch", mod)
    return built


def test_roma_adapter_converts_normalised_warp_to_working_pixels(fake_romatch):
    matcher = build_matcher("roma", MatchConfig(roma_width=1920))
    img = torch.rand(H, W, 3)
    out = matcher.match(img, img, init=None)
    assert out.warp.shape == (H, W, 2) and out.certainty.shape == (H, W)
    assert torch.allclose(out.warp, _expected(), atol=1e-3)
    assert torch.allclose(out.certainty, torch.full((H, W), 0.8))
    assert fake_romatch[0].res == (1442, 1918)  # multiples of 14 near 1920 x 1440 for a 4:3 view


def test_romav2_adapter(monkeypatch):
    mod = types.ModuleType("romav2")

    class RoMaV2:
        def to(self, device):
            return self

        def eval(self):
            return self

        def match(self, im_a, im_b):
            assert im_a.size == (W, H)
            _, b = _shifted(24, 32)
            return {"warp_AB": b[None], "overlap_AB": torch.full((1, 24, 32, 1), 0.6)}

    mod.RoMaV2 = RoMaV2
    monkeypatch.setitem(sys.modules, "romav2", mod)
    out = build_matcher("romav2", MatchConfig()).match(torch.rand(H, W, 3), torch.rand(H, W, 3))
    assert torch.allclose(out.warp, _expected(), atol=1e-3)
    assert torch.allclose(out.certainty, torch.full((H, W), 0.6))


@pytest.mark.parametrize("name, package", [("roma", "romatch"), ("romav2", "romav2")])
def test_missing_package_names_the_install(monkeypatch, name, package):
    monkeypatch.setitem(sys.modules, package, None)
    with pytest.raises(ImportError, match=package):
        build_matcher(name, MatchConfig())


def test_unknown_matcher_lists_the_known_ones():
    from ggpt.types import ValidationError

    with pytest.raises(ValidationError, match="default"):
        build_matcher("sift-gpt", MatchConfig())
