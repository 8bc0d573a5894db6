"""Walk-through cameras: the rounded route, free space, overlap-driven spacing held against a brute-force scan."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from ggpt.synth.correspondence import covisibility
from ggpt.synth.render import Renderer
from ggpt.synth.suite import suite_world
from ggpt.synth.views import ViewSampling, _intrinsics, _Probe
from ggpt.synth.walk import (WALK_STYLES, Route, in_free_space, overlap_stats, pair_overlap, sample_walk,
                             walk_candidate, walk_pose)
from ggpt.types import Cameras

CFG = ViewSampling(width=48, height=36, probe_width=48)
STYLE = replace(WALK_STYLES["indoor"], spacing=0.08)
N = 18


@pytest.fixture(scope="module")
def tiny_walk():
    world = suite_world(np.random.default_rng(3), 3)
    renderer = Renderer(world)
    walk = sample_walk(world, renderer, N, np.random.default_rng(3), CFG, STYLE)
    return world, renderer, walk


def test_route_rounds_a_right_angle_by_the_radius():
    r = 1.0
    route = Route(np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 3.0]]), radius=r, step=0.01)
    assert route.length == pytest.approx(7.0 - 2 * r + np.pi * r / 2, abs=1e-3)  # two tangents replaced by an arc
    np.testing.assert_allclose(route.at(0.0), [0, 0], atol=1e-9)
    np.testing.assert_allclose(route.at(route.length), [4, 3], atol=1e-9)
    mid = route.at(3.0 + np.pi * r / 4)  # the middle of the arc, centred at (3, 1)
    np.testing.assert_allclose(np.linalg.norm(mid - [3.0, 1.0]), r, atol=1e-3)
    t = route.tangent(np.linspace(0, route.length, 50))
    np.testing.assert_allclose(np.linalg.norm(t, axis=1), 1, atol=1e-9)
    step = np.linalg.norm(np.diff(route.points, axis=0), axis=1)
    assert step.max() <= 0.0101 and step.min() > 0  # densely sampled, no repeated points
    # a short leg caps the radius at 0.45 of it; repeated and collinear corners are harmless
    short = Route(np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [2.0, 0.4]]), radius=5.0, step=0.01)
    assert short.length == pytest.approx(2.4 - 2 * 0.18 + np.pi * 0.18 / 2, abs=1e-3)
    with pytest.raises(ValueError, match="two distinct"):
        Route(np.zeros((3, 2)), 1.0)


def _free_slow(world, c, margin=0.15):
    """in_free_space by hand: inside some cell (a loop), outside the free box never, no obstacle within margin."""
    inside = False
    for lo, hi in world.meta["cells"]:
        if all(lo[a] <= c[a] <= hi[a] for a in range(3)):
            inside = True
    if not inside or any(c[a] < world.free_box[0][a] or c[a] > world.free_box[1][a] for a in range(3)):
        return False
    for lo, hi in world.obstacles:
        if all(lo[a] - margin < c[a] < hi[a] + margin for a in range(3)):
            return False
    return True


def test_free_space_matches_brute_force(tiny_walk):
    world, _, walk = tiny_walk
    rng = np.random.default_rng(0)
    lo, hi = world.free_box
    pts = rng.uniform(lo, hi, (400, 3))
    pts = np.concatenate([pts, walk.cameras.centers.numpy()])
    fast = np.array([in_free_space(world, p) for p in pts])
    slow = np.array([_free_slow(world, p) for p in pts])
    np.testing.assert_array_equal(fast, slow)
    assert 0.2 < fast.mean() < 0.95  # both kinds of points are there


def test_every_camera_and_the_route_between_are_in_free_space(tiny_walk):
    world, _, walk = tiny_walk
    for c in walk.cameras.centers.numpy():
        assert _free_slow(world, c)
    h = float(walk.cameras.centers[:, 2].mean())
    for s in np.arange(walk.arc[0], walk.arc[-1], 0.05):  # the floor path walked, at eye height
        xy = walk.route.at(s)
        assert _free_slow(world, np.array([xy[0], xy[1], h]), margin=0.1), s


def test_steps_are_the_farthest_that_keep_the_drawn_overlap(tiny_walk):
    """The greedy spacing held against a plain scan of every candidate along the route."""
    world, renderer, walk = tiny_walk
    probe = _Probe(renderer, _intrinsics(np.random.default_rng(3), CFG), CFG)  # sample_walk's first draw
    route, motion = walk.route, walk.motion
    assert len(walk.targets) == N - 1 and ((walk.targets >= 0.72) & (walk.targets <= 0.8)).all()
    for i in range(N - 1):
        s0 = walk.arc[i]
        E0 = walk_pose(route, s0, STYLE, motion)
        np.testing.assert_allclose(E0, walk.cameras.extrinsics[i].numpy(), atol=1e-5)
        d0 = probe.depth(E0)
        cands, s = [], s0 + STYLE.min_step
        while s <= min(s0 + STYLE.max_step, route.length) + 1e-9:
            c = walk_candidate(world, probe, route, s, STYLE, motion)
            if c is not None:
                cands.append((s, pair_overlap(probe, d0, E0, c[1], c[0])))
            s += STYLE.spacing
        keep = []
        for s, ov in cands:  # candidates in order until the first that falls short of the target
            if ov < walk.targets[i]:
                break
            keep.append(s)
        expected = keep[-1] if keep else cands[0][0]
        assert walk.arc[i + 1] == pytest.approx(expected, abs=1e-9), i
        if not keep:
            assert cands[0][1] >= STYLE.min_overlap


def test_neighbours_overlap_and_far_views_overlap_less(tiny_walk):
    _, renderer, walk = tiny_walk
    o = walk.overlap
    sym = (o + o.T) / 2
    cons = np.diag(sym, 1)
    assert cons.min() >= STYLE.min_overlap - 0.02 and np.median(cons) >= 0.7
    far = np.array([sym[i, k] for i in range(N) for k in range(i + 10, N)])
    assert far.mean() < 0.5 * cons.mean()
    steps = np.linalg.norm(np.diff(walk.cameras.centers.numpy(), axis=0), axis=1)
    assert steps.min() > 0.5 * STYLE.min_step  # every view moves: no pure rotation
    z = walk.cameras.centers[:, 2].numpy()
    assert (z >= STYLE.height[0] - STYLE.bob - 1e-6).all() and (z <= STYLE.height[1] + STYLE.bob + 1e-6).all()
    # the stored overlap is the probe's: the same as the covisibility of independently rendered probe depths
    probe = _Probe(renderer, _intrinsics(np.random.default_rng(3), CFG), CFG)
    d = torch.stack([probe.depth(walk_pose(walk.route, s, STYLE, walk.motion)) for s in walk.arc])
    cams = Cameras(walk.cameras.extrinsics, torch.tensor(probe.K, dtype=torch.float32).expand(N, 3, 3).clone(),
                   d.shape[2], d.shape[1])
    np.testing.assert_allclose(covisibility(d, cams).numpy(), o, atol=1e-6)


def test_overlap_stats_by_hand():
    o = np.eye(4)
    o[0, 1], o[1, 0] = 0.6, 1.0  # pair (0, 1): 0.8
    o[1, 2] = o[2, 1] = 0.7
    o[2, 3], o[3, 2] = 0.9, 0.7  # pair (2, 3): 0.8
    o[0, 3], o[3, 0] = 0.02, 0.06  # pair (0, 3): 0.04
    o[0, 2] = o[2, 0] = 0.3
    st = overlap_stats(o, far=2)
    assert st["consecutive_median"] == pytest.approx(0.8) and st["consecutive_min"] == pytest.approx(0.7)
    assert st["far_pairs"] == 3  # (0, 2), (0, 3), (1, 3)
    assert st["far_share_below"] == pytest.approx(2 / 3)  # (0, 3) and (1, 3) below 5 %
    assert st["far_max"] == pytest.approx(0.3)
    assert overlap_stats(np.eye(2), far=15)["far_share_below"] is None
