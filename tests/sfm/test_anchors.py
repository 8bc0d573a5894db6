import sys
import types

import pytest
import torch

from ggpt.sfm.anchors import SALIENCY, AnchorConfig, register_saliency, saliency, select_anchors


def test_anchors_are_eligible_local_maxima_first_then_by_score():
    score = torch.zeros(2, 8, 8)
    score[0, 2, 2], score[0, 2, 3] = 5.0, 4.0  # (3, 2) is next to a stronger pixel: not a local maximum
    score[0, 6, 6] = 1.0
    score[0, 0, 7] = 9.0  # not eligible
    eligible = torch.ones(2, 8, 8, dtype=torch.bool)
    eligible[0, 0, 7] = False
    eligible[1] = False
    eligible[1, 4, 1] = True
    views, pix = select_anchors(score, eligible, AnchorConfig(per_view=3, nms_radius=1))
    got = [(int(v), tuple(p.tolist())) for v, p in zip(views, pix)]
    assert got[:2] == [(0, (2, 2)), (0, (6, 6))]  # the two local maxima, strongest first
    assert got[2][0] == 0 and got[2][1] != (7, 0)  # then the best remaining eligible pixel
    assert (1, (1, 4)) in got and len(got) == 4  # view 1 has a single eligible pixel


def test_per_view_budget_and_eligibility_on_an_image():
    g = torch.rand(3, 40, 50)
    eligible = torch.rand(3, 40, 50) > 0.3
    views, pix = select_anchors(saliency(g, "shi_tomasi"), eligible, AnchorConfig(per_view=100))
    assert torch.bincount(views, minlength=3).tolist() == [100, 100, 100]
    assert eligible[views, pix[:, 1], pix[:, 0]].all()
    assert len(set(zip(views.tolist(), map(tuple, pix.tolist())))) == 300  # no duplicates


def test_harris_responds_to_a_corner_more_than_to_an_edge_or_flat():
    g = torch.zeros(1, 21, 21)
    g[0, 10:, 10:] = 1.0  # one corner at (10, 10), edges along row 10 and column 10
    s = saliency(g, "harris")[0]
    corner, edge, flat = s[9:12, 9:12].max(), s[15, 9:12].max(), s[3, 3]
    assert corner > 0 >= edge and flat == 0


def test_unknown_backend_and_missing_superpoint_say_what_to_do(monkeypatch):
    with pytest.raises(KeyError, match="harris"):
        saliency(torch.zeros(1, 4, 4), "nope")
    monkeypatch.setitem(sys.modules, "lightglue", None)  # makes `import lightglue` fail
    with pytest.raises(ImportError, match="lightglue"):
        saliency(torch.zeros(1, 4, 4), "superpoint")


def test_superpoint_adapter_with_a_fake_package(monkeypatch):
    class FakeSuperPoint:
        def __init__(self, **kwargs):
            pass

        def eval(self):
            return self

        def __call__(self, data):
            assert data["image"].shape == (1, 1, 6, 7)
            return {"keypoints": torch.tensor([[[2.2, 3.9], [6.0, 0.0]]]), "keypoint_scores": torch.tensor([[0.5, 0.9]])}

    monkeypatch.setitem(sys.modules, "lightglue", types.SimpleNamespace(SuperPoint=FakeSuperPoint))
    s = saliency(torch.zeros(2, 6, 7), "superpoint")
    assert s.shape == (2, 6, 7) and s[0, 4, 2] == 0.5 and s[1, 0, 6] == pytest.approx(0.9) and s.sum() == pytest.approx(2.8)


def test_registry_takes_new_backends():
    @register_saliency("test_ones")
    def ones(gray):
        return torch.ones_like(gray)

    try:
        assert torch.equal(saliency(torch.zeros(1, 2, 2), "test_ones"), torch.ones(1, 2, 2))
    finally:
        SALIENCY.pop("test_ones")
