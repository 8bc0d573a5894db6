import pytest
import torch

from ggpt.matching.pairs import (
    bounded_partners,
    components,
    covisibility,
    greedy_partners,
    score_stride,
    select_pairs,
    triangulable,
)


def _plane_prior(xs, width=32, height=24, f=30.0, depth_noise=None):
    """A plane at z = 1 seen by cameras at x = xs (looking along +z); the prior is exact."""
    from ggpt.geometry.camera import depth_to_world
    from ggpt.types import Cameras, Prior

    n = len(xs)
    K = torch.tensor([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1]]).expand(n, 3, 3).clone()
    E = torch.eye(4).repeat(n, 1, 1)
    E[:, 0, 3] = -torch.tensor(xs, dtype=torch.float32)
    depths = torch.ones(n, height, width) if depth_noise is None else depth_noise
    points = depth_to_world(depths, E, K)
    return Prior(points, torch.ones(n, height, width), Cameras(E, K, width, height))


def _covisibility_slow(prior, stride, tol):
    """Every sampled pixel of every view projected into every camera, one at a time."""
    n, h, w, _ = prior.points.shape
    E, K = prior.cameras.extrinsics.double(), prior.cameras.intrinsics.double()
    pts = prior.points.double()
    depth = torch.stack([(pts[k].reshape(-1, 3) @ E[k, :3, :3].T + E[k, :3, 3])[:, 2].reshape(h, w) for k in range(n)])
    vis, agree = torch.zeros(n, n), torch.zeros(n, n)
    for i in range(n):
        samples = pts[i, ::stride, ::stride].reshape(-1, 3)
        for k in range(n):
            if k == i:
                continue
            a = b = 0
            for X in samples:
                c = E[k, :3, :3] @ X + E[k, :3, 3]
                x, y = (K[k, 0, 0] * c[0] + K[k, 0, 2] * c[2]) / c[2], (K[k, 1, 1] * c[1] + K[k, 1, 2] * c[2]) / c[2]
                if c[2] > 0 and -0.5 <= x <= w - 0.5 and -0.5 <= y <= h - 0.5:
                    a += 1
                    d = depth[k, min(max(round(float(y)), 0), h - 1), min(max(round(float(x)), 0), w - 1)]
                    b += int(abs(c[2] - d) <= tol * abs(d))
            vis[i, k], agree[i, k] = a / len(samples), b / len(samples)
    return vis, agree


def test_covisibility_matches_a_per_point_twin():
    g = torch.Generator().manual_seed(0)
    depth = 1.0 + 0.4 * torch.rand(4, 12, 16, generator=g)  # rough depth: some points disagree
    prior = _plane_prior([0.0, 0.1, 0.25, 0.5], width=16, height=12, f=15.0, depth_noise=depth)
    for stride in (1, 3):
        fast = covisibility(prior, stride, depth_tol=0.15)
        slow = _covisibility_slow(prior, stride, 0.15)
        assert torch.allclose(fast[0], slow[0], atol=1e-6) and torch.allclose(fast[1], slow[1], atol=1e-6)
    vis, agree = fast
    assert (agree <= vis).all() and (agree < vis).any() and (vis.diagonal() == 0).all()


def test_a_walk_keeps_neighbours_and_stays_connected():
    xs = [0.1 * j for j in range(12)]  # 0.1 at f = 30, width 32: 3 px a step, neighbours overlap 90 %
    prior = _plane_prior(xs)
    sel = select_pairs(prior, 12, "auto", partners=2, all_up_to=3)
    chosen = {tuple(p) for p in sel.pairs.tolist()}
    assert not sel.all_pairs and len(chosen) < 12 * 11
    assert all((k, i) in chosen for i, k in chosen)  # both directions
    assert all((j, j + 1) in chosen for j in range(11))  # every neighbour pair
    assert all(abs(i - k) <= 2 for i, k in chosen)
    assert len(set(components(_adjacency(sel.pairs, 12)))) == 1 and sel.isolated == []
    # few views: every overlapping pair, as before pair selection existed
    few = select_pairs(prior.subset(list(range(3))), 3, "auto", partners=2, all_up_to=0)
    assert few.all_pairs and len(few.pairs) == 6
    assert len(select_pairs(prior, 12, "all").pairs) == len(
        [(i, k) for i in range(12) for k in range(12) if i != k and 1 - abs(xs[i] - xs[k]) * 30 / 32 >= 0.05])  # min_overlap


def test_two_groups_are_bridged_and_non_overlapping_views_are_isolated():
    # two tight groups (1.5-3 px apart) with 15 px between 2 and 3 and one camera far away
    xs = [0.0, 0.05, 0.1, 0.6, 0.65, 0.7, 50.0]
    sel = select_pairs(_plane_prior(xs), 7, "auto", partners=2, all_up_to=0, rank="overlap")
    chosen = {tuple(p) for p in sel.pairs.tolist()}
    assert len(sel.bridges) == 1 and (2, 3) in chosen and (3, 2) in chosen
    assert sel.isolated == [6]
    label = components(_adjacency(sel.pairs, 7))
    assert len(set(label[:6])) == 1 and label[6] != label[0]


def test_without_a_prior_every_pair_is_matched_and_the_stride_bounds_the_cost():
    sel = select_pairs(None, 4)
    assert len(sel.pairs) == 12 and sel.all_pairs
    assert score_stride(5, 388, 518) == 1
    for n in (8, 16, 50, 100):
        s = score_stride(n, 388, 518)
        assert n * n * 388 * 518 / s**2 <= 16_000_000 < n * n * 388 * 518 / max(s - 1, 1) ** 2 or s == 1


def _adjacency(pairs, n):
    a = torch.zeros(n, n, dtype=torch.bool)
    a[pairs[:, 0], pairs[:, 1]] = True
    return a


def test_up_to_eight_views_every_overlapping_pair_is_matched():
    prior = _plane_prior([0.1 * j for j in range(8)])
    sel = select_pairs(prior, 8, "auto", partners=2)
    assert sel.all_pairs and len(sel.pairs) == 56
    assert not select_pairs(prior, 8, "auto", partners=2, all_up_to=7).all_pairs


def _wide_slow(prior, stride, tol, min_deg):
    """Per sampled point of view i and view k: agrees with k's depth and the rays meet at >= min_deg."""
    import math

    n, h, w, _ = prior.points.shape
    E, K = prior.cameras.extrinsics.double(), prior.cameras.intrinsics.double()
    pts = prior.points.double()
    C = [-(E[k, :3, :3].T @ E[k, :3, 3]) for k in range(n)]
    depth = torch.stack([(pts[k].reshape(-1, 3) @ E[k, :3, :3].T + E[k, :3, 3])[:, 2].reshape(h, w) for k in range(n)])
    out = []
    for i in range(n):
        samples = pts[i, ::stride, ::stride].reshape(-1, 3)
        m = torch.zeros(n, len(samples), dtype=torch.bool)
        for k in range(n):
            for j, X in enumerate(samples):
                c = E[k, :3, :3] @ X + E[k, :3, 3]
                x, y = (K[k, 0, 0] * c[0] + K[k, 0, 2] * c[2]) / c[2], (K[k, 1, 1] * c[1] + K[k, 1, 2] * c[2]) / c[2]
                if k == i or not (c[2] > 0 and -0.5 <= x <= w - 0.5 and -0.5 <= y <= h - 0.5):
                    continue
                d = depth[k, min(max(round(float(y)), 0), h - 1), min(max(round(float(x)), 0), w - 1)]
                a, b = X - C[i], X - C[k]
                angle = math.degrees(math.acos(max(-1.0, min(1.0, float(a @ b / (a.norm() * b.norm()))))))
                m[k, j] = bool(abs(c[2] - d) <= tol * abs(d)) and angle >= min_deg
        out.append(m)
    return out


def test_triangulable_pixels_match_a_per_point_twin():
    g = torch.Generator().manual_seed(1)
    depth = 1.0 + 0.4 * torch.rand(4, 12, 16, generator=g)
    prior = _plane_prior([0.0, 0.03, 0.1, 0.4], width=16, height=12, f=15.0, depth_noise=depth)
    vis, agree, wide = triangulable(prior, 2, depth_tol=0.15, min_angle_deg=3.0)
    slow = _wide_slow(prior, 2, 0.15, 3.0)
    assert all(torch.equal(a, b) for a, b in zip(wide, slow))
    assert torch.allclose(agree, covisibility(prior, 2)[1])
    assert not wide[0][1].any() or wide[0][1].sum() < wide[0][2].sum()  # 0.03 apart at depth 1-1.4: < 3 deg mostly
    assert wide[0][2].any()


def _greedy_slow(wide, overlap, partners, depth):
    """Greedy coverage spelt out: try every free view, count its new pixels one by one."""
    n, m = wide.shape
    count, picked = [0] * m, []
    free = [bool(overlap[k] > 0) for k in range(n)]
    while len(picked) < partners and any(free):
        best, best_k = -1, None
        for k in range(n):
            if not free[k]:
                continue
            gain = sum(1 for j in range(m) if wide[k, j] and count[j] < depth)
            if gain > best or (gain == best and overlap[k] > overlap[best_k]):
                best, best_k = gain, k
        if best == 0:  # nothing adds coverage: the most overlapping free view
            best_k = max((k for k in range(n) if free[k]), key=lambda k: float(overlap[k]))
        picked.append(best_k)
        free[best_k] = False
        for j in range(m):
            count[j] += int(wide[best_k, j])
    return picked


def test_greedy_partners_matches_the_slow_twin():
    g = torch.Generator().manual_seed(3)
    for trial in range(20):
        n, m = 9, 40
        wide = torch.rand(n, m, generator=g) < torch.rand(n, 1, generator=g) * 0.6
        overlap = torch.rand(n, generator=g) - 0.2  # some views are no candidates
        wide[overlap <= 0] = False
        for partners, depth in ((3, 1), (4, 2), (9, 2)):
            assert greedy_partners(wide, overlap, partners, depth) == _greedy_slow(wide, overlap, partners, depth)


def test_coverage_prefers_partners_that_triangulate():
    # a far plane (z = 1) and steps of 0.02: neighbours meet at 1.1 deg, 3 steps apart at 3.4 deg
    xs = [0.02 * j for j in range(14)]
    prior = _plane_prior(xs, f=200.0, width=64, height=48)
    near = select_pairs(prior, 14, "auto", partners=2, all_up_to=0, rank="overlap")
    wide = select_pairs(prior, 14, "auto", partners=2, all_up_to=0, rank="coverage")
    gap = lambda sel: min(abs(i - k) for i, k in sel.pairs.tolist() if i == 6)  # noqa: E731
    assert gap(near) == 1 and gap(wide) >= 3
    assert len(set(components(_adjacency(wide.pairs, 14)))) == 1


def _bounded_slow(ranked, partners):
    """The degree-bounded graph, one best admissible pair at a time, then one top-up at a time."""
    n = ranked.shape[0]
    chosen = torch.zeros(n, n, dtype=torch.bool)
    degree = [0] * n
    while True:
        best, pair = 0.0, None
        for a in range(n):
            for b in range(a + 1, n):
                ok = not chosen[a, b] and degree[a] < partners and degree[b] < partners
                if ok and float(ranked[a, b]) > best:
                    best, pair = float(ranked[a, b]), (a, b)
        if pair is None:
            break
        chosen[pair] = chosen[pair[::-1]] = True
        degree[pair[0]] += 1
        degree[pair[1]] += 1
    for a in range(n):
        while degree[a] < partners:
            free = [b for b in range(n) if b != a and not chosen[a, b] and float(ranked[a, b]) > 0]
            if not free:
                break
            b = max(free, key=lambda b: float(ranked[a, b]))
            chosen[a, b] = chosen[b, a] = True
            degree[a] += 1
            degree[b] += 1
    return chosen


def test_bounded_partners_match_the_slow_twin_and_reach_their_degree():
    g = torch.Generator().manual_seed(5)
    for trial in range(20):
        n = 11
        r = torch.rand(n, n, generator=g) - 0.25  # about a quarter of the pairs are no candidates
        ranked = torch.minimum(r, r.T)
        ranked.fill_diagonal_(-1.0)
        for partners in (1, 3, 5):
            fast = bounded_partners(ranked, partners)
            assert torch.equal(fast, _bounded_slow(ranked, partners)) and torch.equal(fast, fast.T)
            candidates = (ranked > 0).sum(1)
            assert (fast.sum(1) >= torch.clamp(candidates, max=partners)).all()


def test_bounded_degree_matches_fewer_pairs_than_the_union_and_keeps_the_walk_connected():
    xs = [0.1 * j for j in range(12)]
    prior = _plane_prior(xs)
    union = select_pairs(prior, 12, "auto", partners=3, all_up_to=0)
    bounded = select_pairs(prior, 12, "auto", partners=3, all_up_to=0, degree="bounded")
    assert len(bounded.pairs) < len(union.pairs)
    chosen = {tuple(p) for p in bounded.pairs.tolist()}
    assert all((k, i) in chosen for i, k in chosen) and all((j, j + 1) in chosen for j in range(11))
    assert len(set(components(_adjacency(bounded.pairs, 12)))) == 1
    degree = _adjacency(bounded.pairs, 12).sum(1)
    assert (degree >= 3).all() and (degree == 3).sum() >= 8
    with pytest.raises(ValueError, match="coverage"):
        select_pairs(prior, 12, "auto", partners=3, all_up_to=0, rank="coverage", degree="bounded")
