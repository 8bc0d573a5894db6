import numpy as np
import torch

from ggpt.sfm.acceptance import AcceptanceConfig, SparseEvidence, accept_ba, held_out_error, symmetric_epipolar_distance
from ggpt.sfm.anchors import AnchorConfig, held_out_pixels, saliency, select_anchors
from ggpt.sfm.bench import camera_errors
from ggpt.sfm.bundle_adjustment import BAConfig, bundle_adjust
from ggpt.sfm.masks import match_masks
from ggpt.sfm.synthetic import box_cameras, box_room, perturb_cameras
from ggpt.sfm.tracks import Tracks, tracks_from_anchors
from ggpt.sfm.triangulation import triangulate_dlt


def _slow_held_out(tracks: Tracks, cameras, views):
    """Per track, one at a time: DLT of its observations in ``views``, mean reprojection error by hand."""
    P = cameras.proj.double().numpy()
    out = []
    for j in range(len(tracks)):
        obs = [v for v in views if bool(tracks.visible[j, v])]
        if len(obs) < 2:
            out.append(np.nan)
            continue
        pix = tracks.pixels[j, obs].double()
        X = triangulate_dlt(pix[None], torch.ones(1, len(obs), dtype=torch.bool), cameras.proj[obs].double(),
                            dtype=torch.float64)[0].numpy()
        errs = []
        for v in obs:
            p = P[v] @ np.append(X, 1.0)
            errs.append(np.nan if p[2] <= 0 else np.linalg.norm(p[:2] / p[2] - tracks.pixels[j, v].double().numpy()))
        out.append(np.mean(errs))
    return np.array(out)


def _tracks(room, per_view=64, seed=0):
    m_ba, _ = match_masks(room.matches)
    eligible = room.matches.per_view_any(m_ba)
    av, ap = select_anchors(saliency(room.views.gray()), eligible, AnchorConfig(per_view=per_view))
    hv, hp = held_out_pixels(eligible, av, ap, per_view, seed)
    return tracks_from_anchors(room.matches, m_ba, av, ap), tracks_from_anchors(room.matches, m_ba, hv, hp), \
        room.points[av, ap[:, 1], ap[:, 0]]


def test_held_out_error_matches_per_track_least_squares():
    room = box_room(4, 64, 48, noise_px=0.5)
    _, heldout, _ = _tracks(room)
    cams = perturb_cameras(room.cameras, rot_deg=0.5, trans=0.02)
    fast = held_out_error(heldout, cams, [0, 1, 2, 3]).per_track.numpy()
    slow = _slow_held_out(heldout, cams, [0, 1, 2, 3])
    assert np.isfinite(fast).sum() > 50
    both = np.isfinite(fast) & np.isfinite(slow)
    assert both.sum() >= 0.95 * np.isfinite(slow).sum()
    np.testing.assert_allclose(fast[both], slow[both], rtol=1e-6, atol=1e-6)


def test_held_out_pixels_avoid_the_anchors_and_are_eligible():
    room = box_room(3, 64, 48)
    m_ba, _ = match_masks(room.matches)
    eligible = room.matches.per_view_any(m_ba)
    av, ap = select_anchors(saliency(room.views.gray()), eligible, AnchorConfig(per_view=100))
    hv, hp = held_out_pixels(eligible, av, ap, 50)
    assert len(hv) == 150
    assert eligible[hv, hp[:, 1], hp[:, 0]].all()
    anchors = set(zip(av.tolist(), ap[:, 0].tolist(), ap[:, 1].tolist()))
    assert not anchors & set(zip(hv.tolist(), hp[:, 0].tolist(), hp[:, 1].tolist()))


def test_perturbed_cameras_are_accepted_and_exact_ones_are_not_replaced():
    room = box_room(4, 96, 72, noise_px=0.3)
    tracks, heldout, points = _tracks(room, 128)
    views = [0, 1, 2, 3]
    prior = perturb_cameras(room.cameras, rot_deg=1.0, trans=0.05)
    ba = bundle_adjust(prior, points, tracks, views)
    ok, reason, info = accept_ba(heldout, prior, ba.cameras, views)
    assert ok and info["heldout_ba_px"] < 0.5 * info["heldout_prior_px"], reason
    # the exact cameras: nothing BA does can be 10 % better on held-out tracks with 0.3 px noise
    ba = bundle_adjust(room.cameras, points, tracks, views)
    ok, reason, info = accept_ba(heldout, room.cameras, ba.cameras, views)
    assert not ok and "not 10% better" in reason and info["ba_failed_check"] == "heldout_gain"


def test_a_view_made_much_worse_is_rejected_even_if_the_median_improves():
    room = box_room(6, 96, 72, noise_px=0.2)
    _, heldout, _ = _tracks(room, 128)
    views = list(range(6))
    prior = perturb_cameras(room.cameras, rot_deg=1.0, trans=0.05)
    bad = perturb_cameras(room.cameras, rot_deg=0.0, trans=0.0)  # exact, but for view 5
    bad.extrinsics[5] = perturb_cameras(room.cameras.subset([5]), rot_deg=3.0, trans=0.0, seed=7).extrinsics[0]
    ok, reason, info = accept_ba(heldout, prior, bad, views, AcceptanceConfig(min_gain=0.1))
    assert info["heldout_prior_px"] > 1.1 * info["heldout_ba_px"]  # the median alone would accept it
    assert not ok and reason.startswith("view 5") and info["ba_failed_check"] == "view_error", reason


def test_near_degenerate_ba_improves_held_out_error_or_keeps_the_prior():
    """Two-view tracks, a narrow field of view (~15 deg) and a free focal length: BA is near-degenerate.

    Started from the exact cameras, it must not be accepted unless the held-out matches say it is better,
    and whatever it decides, the cameras used stay within a fraction of a degree of the truth.
    """
    w, h = 96, 72
    cams = box_cameras(4, w, h, focal=w / 2 / np.tan(np.deg2rad(7.5)), spread=0.3, seed=3)
    room = box_room(cameras=cams, noise_px=0.3)
    m_ba, _ = match_masks(room.matches)
    eligible = room.matches.per_view_any(m_ba)
    av, ap = select_anchors(saliency(room.views.gray()), eligible, AnchorConfig(per_view=128))
    tracks = tracks_from_anchors(room.matches, m_ba, av, ap)
    # keep one other observation per track: two-view tracks
    g = torch.Generator().manual_seed(0)
    vis = tracks.visible.clone()
    for j in range(len(vis)):
        others = [k for k in torch.nonzero(vis[j]).flatten().tolist() if k != int(av[j])]
        keep = others[int(torch.randint(len(others), (1,), generator=g))] if others else None
        vis[j] = False
        vis[j, av[j]] = True
        if keep is not None:
            vis[j, keep] = True
    tracks = Tracks(tracks.pixels, vis, tracks.anchor_view, tracks.anchor_pixel)
    hv, hp = held_out_pixels(eligible, av, ap, 64)
    heldout = tracks_from_anchors(room.matches, m_ba, hv, hp)
    views = list(range(4))
    ba = bundle_adjust(cams, room.points[av, ap[:, 1], ap[:, 0]], tracks, views, BAConfig())
    ok, reason, info = accept_ba(heldout, cams, ba.cameras, views)
    used = ba.cameras if ok else cams
    if ok:
        assert info["heldout_ba_px"] <= 0.9 * info["heldout_prior_px"]
    else:
        assert used is cams
    assert camera_errors(used, room.cameras)["rel_rot_deg"] < 0.5


def test_ba_that_leaves_the_trust_region_around_the_prior_is_rejected():
    room = box_room(4, 96, 72, noise_px=0.3)
    _, heldout, _ = _tracks(room, 128)
    views = [0, 1, 2, 3]
    prior = perturb_cameras(room.cameras, rot_deg=1.0, trans=0.05)
    far = perturb_cameras(room.cameras, rot_deg=0.0, trans=0.0)
    far.extrinsics[2] = perturb_cameras(room.cameras.subset([2]), rot_deg=12.0, trans=0.0, seed=3).extrinsics[0]
    ok, reason, info = accept_ba(heldout, prior, far, views)
    assert not ok and "relative rotation" in reason and info["ba_rotation_change_deg"] > 10
    assert info["ba_failed_check"] == "trust_region"
    zoomed = perturb_cameras(room.cameras, rot_deg=0.0, trans=0.0)
    zoomed.intrinsics[:, :2, :2] *= 1.2
    ok, reason, info = accept_ba(heldout, prior, zoomed, views)
    assert not ok and "focal" in reason and abs(info["ba_focal_change"] - 0.2) < 0.01
    assert info["ba_failed_check"] == "focal"


def _slow_symmetric_epipolar(pa, pb, F):
    """One match at a time: the epipolar line of each point in the other view, point-line distance."""
    F = F.numpy()
    out = []
    for a, b in zip(pa.numpy(), pb.numpy()):
        xa, xb = np.append(a, 1.0), np.append(b, 1.0)
        lb, la = F @ xa, F.T @ xb
        out.append(0.5 * (abs(xb @ lb) / np.hypot(lb[0], lb[1]) + abs(xa @ la) / np.hypot(la[0], la[1])))
    return np.array(out)


def _evidence(cameras, views, num=200, noise_px=0.3, seed=0):
    """Sparse matches of every pair: projections of points on the room's walls seen by both, plus noise."""
    from ggpt.geometry.camera import project

    g = torch.Generator().manual_seed(seed)
    room = box_room(cameras=cameras)
    pts = room.points.reshape(-1, 3)
    pts = pts[torch.randperm(len(pts), generator=g)[:2000]]
    pix, z = project(pts.expand(len(cameras), -1, -1), cameras.extrinsics, cameras.intrinsics)
    pix = pix + noise_px * torch.randn(pix.shape, generator=g)
    inside = (z > 0) & (pix[..., 0] > 0) & (pix[..., 1] > 0) & (pix[..., 0] < cameras.width - 1) & \
        (pix[..., 1] < cameras.height - 1)
    pairs = {}
    for i, a in enumerate(views):
        for b in views[i + 1:]:
            both = (inside[a] & inside[b]).nonzero()[:num, 0]
            pairs[(a, b)] = (pix[a, both].double(), pix[b, both].double())
    return SparseEvidence(pairs)


def test_symmetric_epipolar_distance_matches_the_slow_twin():
    from ggpt.sfm.triangulation import fundamental_matrices

    cams = box_cameras(3, 96, 72)
    ev = _evidence(perturb_cameras(cams, rot_deg=2.0, trans=0.0), [0, 1, 2])
    F = fundamental_matrices(cams)[0, 2]
    pa, pb = ev.pairs[(0, 2)]
    np.testing.assert_allclose(symmetric_epipolar_distance(pa, pb, F).numpy(), _slow_symmetric_epipolar(pa, pb, F),
                               rtol=1e-9, atol=1e-9)


def test_a_large_turn_is_accepted_only_when_independent_sparse_matches_confirm_it():
    room = box_room(4, 96, 72, noise_px=0.3)
    _, heldout, _ = _tracks(room, 128)
    views = [0, 1, 2, 3]
    truth = room.cameras
    off = perturb_cameras(truth, rot_deg=0.0, trans=0.0)  # a prior 14 degrees off on view 2
    off.extrinsics[2] = perturb_cameras(truth.subset([2]), rot_deg=14.0, trans=0.0, seed=3).extrinsics[0]
    evidence = _evidence(truth, views)
    calls = []

    def lazy():
        calls.append(1)
        return evidence

    assert not accept_ba(heldout, off, truth, views)[0]  # beyond the trust region, no evidence: rejected
    ok, reason, info = accept_ba(heldout, off, truth, views, evidence=lazy)
    assert ok and "confirmed" in reason and info["ba_move_confirmed"] == 1.0
    ok, reason, _ = accept_ba(heldout, truth, off, views, evidence=lazy)  # BA turning the right cameras away
    assert not ok and "not confirmed" in reason
    unseen = SparseEvidence({k: v for k, v in evidence.pairs.items() if k != (1, 2)})  # a turned pair not matched
    assert accept_ba(heldout, off, truth, views, evidence=lambda: unseen)[0]  # its views confirm it through others
    few = SparseEvidence({k: (a[:9], b[:9]) for k, (a, b) in evidence.pairs.items()})  # 27 per view
    ok, reason, info = accept_ba(heldout, off, truth, views, evidence=lambda: few)
    assert not ok and "sparse matches to confirm" in reason
    assert len(info["blamed_views"]) == 1 and f"view {info['blamed_views'][0]}:" in reason  # held on a retry
    ok, reason, _ = accept_ba(heldout, off, truth, views, AcceptanceConfig(confirmed_rotation_change_deg=12.0),
                              evidence=lazy)
    assert not ok and "not confirmed" not in reason  # beyond what any evidence may confirm
    assert len(calls) == 2
    near = perturb_cameras(truth, rot_deg=1.0, trans=0.05)
    assert accept_ba(heldout, near, truth, views, AcceptanceConfig(veto_by_sparse=False), evidence=lazy)[0]
    assert len(calls) == 2  # inside the trust region, without the veto, the evidence is never computed
    assert accept_ba(heldout, near, truth, views, evidence=lazy)[0]
    assert len(calls) == 3  # the veto reads it once


def _slow_view_epipolar(evidence, cameras, views):
    """Per view, every match of every pair it is in, one at a time; the median by sorting."""
    from ggpt.sfm.triangulation import fundamental_matrices

    F = fundamental_matrices(cameras)
    out = {}
    for v in views:
        d = []
        for (a, b), (pa, pb) in evidence.pairs.items():
            if v in (a, b) and a in views and b in views:
                d += list(_slow_symmetric_epipolar(pa, pb, F[a, b]))
        if d:
            d = sorted(d)
            out[v] = (d[(len(d) - 1) // 2], len(d))  # torch's median: the lower of the two middle values
    return out


def test_view_epipolar_matches_the_slow_twin():
    from ggpt.sfm.acceptance import view_epipolar

    cams = box_cameras(4, 96, 72)
    ev = _evidence(cams, [0, 1, 2, 3], num=41)
    off = perturb_cameras(cams, rot_deg=1.5, trans=0.02)
    fast, slow = view_epipolar(ev, off, [0, 1, 3]), _slow_view_epipolar(ev, off, [0, 1, 3])
    assert sorted(fast) == sorted(slow) == [0, 1, 3]
    for v in slow:
        assert fast[v][1] == slow[v][1]
        np.testing.assert_allclose(fast[v][0], slow[v][0], rtol=1e-9)


def test_sparse_matches_veto_a_bundle_adjustment_that_moved_a_view_away():
    room = box_room(4, 96, 72, noise_px=0.3)
    _, heldout, _ = _tracks(room, 128)
    views = [0, 1, 2, 3]
    truth = room.cameras
    evidence = _evidence(truth, views)
    away = perturb_cameras(truth, rot_deg=0.0, trans=0.0)
    away.extrinsics[2] = perturb_cameras(truth.subset([2]), rot_deg=3.0, trans=0.0, seed=5).extrinsics[0]
    from ggpt.sfm.acceptance import sparse_veto

    vetoed, info = sparse_veto(evidence, truth, away, views)
    assert 2 in vetoed and info["sparse_worst_ba_px"] > info["sparse_worst_prior_px"] + 1.0
    assert sparse_veto(evidence, away, truth, views)[0] == []  # BA that brings the view back: no veto
    few = SparseEvidence({k: (a[:9], b[:9]) for k, (a, b) in evidence.pairs.items()})
    assert sparse_veto(few, truth, away, views)[0] == []  # 27 a view: too few to speak
    # held-out tracks from the same (here exact) matches: what fooled them is a bias the sparse matches
    # do not share, so BA's cameras are rejected and the view named for a retry
    ok, reason, info = accept_ba(heldout, perturb_cameras(truth, rot_deg=0.2, trans=0.005, seed=1), away, views,
                                 AcceptanceConfig(min_gain=-10.0, view_ratio=100.0), evidence=lambda: evidence)
    assert not ok and "SIFT matches BA never saw" in reason and 2 in info["blamed_views"]


def test_cover_views_names_the_camera_all_turned_pairs_share():
    from ggpt.sfm.acceptance import cover_views

    assert cover_views([(0, 3), (1, 3), (2, 3), (3, 4)]) == [3]
    assert cover_views([(0, 1), (2, 3)]) == [0, 2]
    assert cover_views([]) == []
    pairs = [(0, 1), (1, 2), (2, 3), (0, 4)]
    cover = cover_views(pairs)
    assert all(a in cover or b in cover for a, b in pairs) and len(cover) <= 3


def test_the_trust_region_is_measured_from_the_origin_over_all_rounds():
    room = box_room(4, 96, 72, noise_px=0.3)
    _, heldout, _ = _tracks(room, 128)
    views = [0, 1, 2, 3]
    origin = room.cameras  # the feed-forward prediction
    turned = {}
    for deg in (4.0, 8.0):  # a first round turned view 2 by 4 deg, the second by 4 more about the same axis
        turned[deg] = perturb_cameras(origin, rot_deg=0.0, trans=0.0)
        turned[deg].extrinsics[2] = perturb_cameras(origin.subset([2]), rot_deg=deg, trans=0.0, seed=3).extrinsics[0]
    cfg = AcceptanceConfig(veto_by_sparse=False, min_gain=-10.0, view_ratio=100.0)  # the trust region alone
    ok, _, info = accept_ba(heldout, turned[4.0], turned[8.0], views, cfg)
    assert ok and info["ba_rotation_change_deg"] < 6.0  # this round's step: inside the trust region
    ok, reason, info = accept_ba(heldout, turned[4.0], turned[8.0], views, cfg, origin=origin)
    assert not ok and 7.5 < info["ba_rotation_change_deg"] < 8.5 and "from the prior" in reason
    assert info["blamed_views"] == [2]


def test_a_view_held_at_its_prior_pose_needs_no_confirmation_of_its_own():
    room = box_room(4, 96, 72, noise_px=0.3)
    _, heldout, _ = _tracks(room, 128)
    views = [0, 1, 2, 3]
    truth = room.cameras
    origin = perturb_cameras(truth, rot_deg=10.0, trans=0.0)  # the prior: 10 deg off on every view but 2
    origin.extrinsics[2] = truth.extrinsics[2]
    blind = SparseEvidence({k: v for k, v in _evidence(truth, views).pairs.items() if 2 not in k})  # none on 2
    cfg = AcceptanceConfig(veto_by_sparse=False, min_gain=-10.0, view_ratio=100.0)
    ok, reason, info = accept_ba(heldout, truth, truth, views, cfg, evidence=lambda: blind, origin=origin)
    assert not ok and "view 2: 0 sparse matches" in reason and info["blamed_views"] == [2]
    # BA held view 2 at its prior pose: its pairs turned because the others moved, and they are confirmed
    ok, reason, _ = accept_ba(heldout, truth, truth, views, cfg, evidence=lambda: blind, origin=origin, held=[2])
    assert ok and "confirmed" in reason
