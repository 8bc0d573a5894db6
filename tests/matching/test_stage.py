import pytest
import torch

from ggpt.geometry.camera import pixel_grid
from ggpt.matching import MatchConfig, build_matcher, match_views


class Dense:
    """(N, N, ...) arrays of a ``Matches`` (``Matches.dense``), indexed [i, k] like the old layout."""

    def __init__(self, warp, certainty, cycle_error):
        self.warp, self.certainty, self.cycle_error = warp, certainty, cycle_error


def test_match_views_on_a_plane_recovers_true_shifts_despite_the_prior(plane):
    views, prior, _, shift = plane(prior_offset=0.08)  # prior 8 px off
    sparse = match_views(views, prior, MatchConfig())
    n, h, w = len(views), views.height, views.width
    assert sparse.warp.shape == (n * (n - 1), h, w, 2) and sparse.certainty.shape == (n * (n - 1), h, w)
    m = Dense(*sparse.dense())
    assert (m.certainty[torch.arange(n), torch.arange(n)] == 0).all()
    assert torch.isinf(m.cycle_error[torch.arange(n), torch.arange(n)]).all()
    grid = pixel_grid(h, w)
    for i in range(n):
        for k in range(n):
            if i == k:
                continue
            truth = grid + torch.stack([shift[i, k], torch.tensor(0.0)])
            good = (m.certainty[i, k] > 0.1) & (m.cycle_error[i, k] < 4)
            assert good.float().mean() > 0.5
            err = (m.warp[i, k] - truth).norm(dim=-1)[good]
            assert err.max() < 1.0 and err.median() < 0.1


def test_pairs_without_overlap_are_skipped(plane):
    views, prior, _, _ = plane()
    prior.cameras.extrinsics[2, :3, :3] = torch.diag(torch.tensor([-1.0, 1.0, -1.0]))  # sees nothing of 0, 1
    sparse = match_views(views, prior, MatchConfig())
    assert sparse.pair(0, 2) < 0 and sparse.pair(2, 1) < 0 and len(sparse.pairs) == 2
    m = Dense(*sparse.dense())
    for i, k in [(0, 2), (1, 2)]:
        assert (m.certainty[i, k] == 0).all() and torch.isinf(m.cycle_error[i, k]).all()
        assert (m.warp[i, k] == -1).all()
    assert (m.certainty[0, 1] > 0.1).any()


def test_ensemble_of_two_matchers_is_no_worse(plane):
    views, prior, _, _ = plane()
    single = match_views(views, prior, MatchConfig(matcher="dis"))
    both = match_views(views, prior, MatchConfig(matcher="dis", second="dis"))
    assert torch.equal(both.cycle_error, single.cycle_error)  # the same matcher twice: ties keep the first
    assert torch.equal(both.warp, single.warp)


def test_consistency_weighting_of_the_certainty(plane, monkeypatch):
    from ggpt.matching import base
    from ggpt.matching.base import PairMatch
    from ggpt.matching.cycle import transitive_support

    class Noisy:
        """Matches the plane's true shift plus 0.5 px of noise, certainty 1."""

        def __init__(self, weighting):
            self.consistency_weighting = weighting

        def match(self, image_i, image_k, init=None):
            return PairMatch(init + 0.5 * torch.randn_like(init), torch.ones(init.shape[:2]))

    views, prior, _, _ = plane(prior_offset=0.0)
    for name, weighting in [("plain", False), ("weighted", True)]:
        monkeypatch.setitem(base._REGISTRY, name, lambda config, s=weighting: Noisy(s))
    config = MatchConfig(cycle_sigma_px=1.0, cycle_sigma_alone_px=0.5)
    torch.manual_seed(0)
    plain = match_views(views, prior, MatchConfig(matcher="plain"))
    torch.manual_seed(0)
    weighted = match_views(views, prior, MatchConfig(matcher="weighted", cycle_sigma_px=1.0, cycle_sigma_alone_px=0.5))
    assert torch.equal(plain.warp, weighted.warp)
    support = transitive_support(plain, config.support_px, config.support_views)
    assert support.any() and (~support).any()
    sigma = torch.where(support, 1.0, 0.5)
    expected = plain.certainty * torch.exp(-0.5 * (plain.cycle_error / sigma) ** 2)
    assert torch.allclose(weighted.certainty, expected)
    assert (weighted.certainty < plain.certainty).any()


def test_default_is_the_ensemble_of_dis_and_farneback(plane):
    from ggpt.types import ValidationError

    views, prior, _, _ = plane()
    both = match_views(views, prior, MatchConfig())
    dis = match_views(views, prior, MatchConfig(matcher="dis"))
    farneback = match_views(views, prior, MatchConfig(matcher="farneback"))
    assert torch.equal(both.cycle_error, torch.minimum(dis.cycle_error, farneback.cycle_error))
    with pytest.raises(ValidationError, match="ensemble"):
        build_matcher("default", MatchConfig())


def test_two_views_use_the_pair_sigma(plane, monkeypatch):
    from ggpt.matching import base
    from ggpt.matching.base import PairMatch

    class Noisy:
        consistency_weighting = True

        def match(self, image_i, image_k, init=None):
            return PairMatch(init + 0.5 * torch.randn_like(init), torch.ones(init.shape[:2]))

    views, prior, _, _ = plane(prior_offset=0.0)
    views, prior = views.subset([0, 1]), prior.subset([0, 1])
    monkeypatch.setitem(base._REGISTRY, "noisy", lambda config: Noisy())
    torch.manual_seed(0)
    m = match_views(views, prior, MatchConfig(matcher="noisy", cycle_sigma_pair_px=0.4))
    expected = torch.exp(-0.5 * (m.cycle_error / 0.4) ** 2)
    assert m.pairs.tolist() == [[0, 1], [1, 0]]
    assert torch.allclose(m.certainty, expected)


def test_threaded_matching_gives_the_same_matches(plane):
    views, prior, _, _ = plane(n_views=4)
    one = match_views(views, prior, MatchConfig(workers=1))
    two = match_views(views, prior, MatchConfig(workers=2))
    assert torch.equal(one.pairs, two.pairs) and torch.equal(one.warp, two.warp)
    assert torch.equal(one.certainty, two.certainty) and torch.equal(one.cycle_error, two.cycle_error)


def test_ncc_start_is_searched_once_a_pair_with_the_flows_own_result(plane, monkeypatch):
    """The NCC shift search, hoisted out of the two flows into the starts, changes nothing but its count."""
    import ggpt.matching.default as default
    import ggpt.matching.stage as stage

    views, prior, _, _ = plane(prior_offset=0.3)  # 30 px off
    config = MatchConfig(workers=1).with_shift_search("ncc")
    calls = []

    def counted(*args, **kwargs):
        calls.append(1)
        return default.ncc_shift.__wrapped__(*args, **kwargs)

    counted.__wrapped__ = default.ncc_shift
    monkeypatch.setattr(default, "ncc_shift", counted)
    monkeypatch.setattr(stage, "ncc_shift", counted)
    once = match_views(views, prior, MatchConfig(workers=2).with_shift_search("ncc"))  # the starts on threads too
    hoisted = len(calls)
    calls.clear()
    monkeypatch.setattr(stage, "shared_ncc_shift", lambda *a: None)  # every flow searches its own start
    each = match_views(views, prior, config)
    n = len(views)
    assert hoisted == n * (n - 1) and len(calls) == 2 * n * (n - 1)
    assert torch.equal(once.warp, each.warp) and torch.equal(once.certainty, each.certainty)
    assert torch.equal(once.cycle_error, each.cycle_error)


def test_ncc_start_is_shared_only_by_flows_that_search_alike():
    from dataclasses import replace

    from ggpt.matching.stage import shared_ncc_shift

    ncc = MatchConfig().with_shift_search("ncc")
    assert shared_ncc_shift(ncc, ["dis", "farneback"]) == (ncc.dis.shift_range_px, ncc.dis.shift_min_gain)
    assert shared_ncc_shift(MatchConfig(), ["dis", "farneback"]) is None  # phase correlation: per flow
    assert shared_ncc_shift(replace(ncc, farneback=replace(ncc.farneback, shift_range_px=24)), ["dis", "farneback"]) is None
    assert shared_ncc_shift(ncc, ["dis", "roma"]) is None
