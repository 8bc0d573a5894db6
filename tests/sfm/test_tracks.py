import torch

from ggpt.sfm.tracks import Tracks, chain_tracks, matched_pixels, tracks_from_anchors, view_tracks
from ggpt.types import Matches


def _sparse(warp, mask, pairs=None):
    """Matches of dense (N, N, ...) warps and the mask of its pairs."""
    n, _, h, w, _ = warp.shape
    m = Matches.from_dense(warp, torch.zeros(n, n, h, w), torch.zeros(n, n, h, w), pairs)
    return m, mask[m.pairs[:, 0], m.pairs[:, 1]]


def _dense(matches, mask):
    out = torch.zeros(len(matches), len(matches), matches.height, matches.width, dtype=torch.bool)
    out[matches.pairs[:, 0], matches.pairs[:, 1]] = mask
    return out


def test_tracks_match_a_loop():
    n, h, w = 3, 5, 6
    warp = torch.randn(n, n, h, w, 2) * 10
    mask = torch.rand(n, n, h, w) > 0.5
    views = torch.tensor([0, 1, 2, 2])
    pix = torch.tensor([[0, 0], [5, 4], [3, 2], [1, 3]])
    tr = tracks_from_anchors(*_sparse(warp, mask), views, pix)
    for j, (i, (u, v)) in enumerate(zip(views.tolist(), pix.tolist())):
        for k in range(n):
            if k == i:
                assert tr.visible[j, k] and torch.equal(tr.pixels[j, k], torch.tensor([u, v], dtype=torch.float32))
            else:
                assert tr.visible[j, k] == mask[i, k, v, u]
                assert torch.equal(tr.pixels[j, k], warp[i, k, v, u])
    assert torch.equal(tr.num_views, tr.visible.sum(1))


def test_view_tracks_cover_every_matched_pixel():
    n, h, w = 3, 4, 5
    mask = torch.zeros(n, n, h, w, dtype=torch.bool)
    mask[1, 0, 2, 3] = True
    mask[1, 2, 2, 3] = True
    mask[1, 2, 0, 1] = True
    mask[0, 1, 1, 1] = True  # another view's match: not anchored in view 1
    matches, sparse = _sparse(torch.zeros(n, n, h, w, 2), mask)
    tr, local = view_tracks(matches, sparse, 1)
    assert local == [1, 0, 2]  # the anchor view first, then the views it was matched to
    assert sorted(map(tuple, tr.anchor_pixel.tolist())) == [(1, 0), (3, 2)]
    assert (tr.anchor_view == 0).all()  # local index of view 1
    assert sorted(tr.num_views.tolist()) == [2, 3]
    assert len(matched_pixels(matches, sparse, 1)) == 2
    # without the pair (1, 0) view 0 is not among the local views
    matches, sparse = _sparse(torch.zeros(n, n, h, w, 2), mask, torch.tensor([[1, 2], [2, 1], [0, 1]]))
    tr, local = view_tracks(matches, sparse, 1)
    assert local == [1, 2] and sorted(tr.num_views.tolist()) == [2, 2]


def test_tracks_skip_views_that_were_not_matched():
    n, h, w = 3, 2, 2
    warp = torch.randn(n, n, h, w, 2)
    mask = torch.ones(n, n, h, w, dtype=torch.bool)
    matches, sparse = _sparse(warp, mask, torch.tensor([[0, 1], [1, 0]]))
    tr = tracks_from_anchors(matches, sparse, torch.tensor([0, 2]), torch.tensor([[1, 1], [0, 0]]))
    assert tr.visible.tolist() == [[True, True, False], [False, False, True]]
    assert (tr.pixels[0, 2] == -1).all()


def _slow_chain(tracks, warp, mask, agree_px):
    """One hop, one track and one view at a time: proposals T[k, l](p_k) through every observed view k."""
    from ggpt.matching.cycle import sample_bilinear

    n, _, h, w = mask.shape
    pixels, visible = tracks.pixels.clone(), tracks.visible.clone()
    for j in range(len(tracks)):
        for l in range(n):
            if tracks.visible[j, l]:
                continue
            props = []
            for k in range(n):
                if k == l or not tracks.visible[j, k]:
                    continue
                p = tracks.pixels[j, k]
                u, v = int(p[0].round().clamp(0, w - 1)), int(p[1].round().clamp(0, h - 1))
                if not mask[k, l, v, u]:
                    continue
                val, inside = sample_bilinear(warp[k, l][None], p.reshape(1, 1, 1, 2))
                if inside.item() and torch.isfinite(val).all():
                    props.append(val.reshape(2).double())
            if props:
                P = torch.stack(props)
                spread = (P - P.mean(0)).square().sum(1).mean().sqrt()
                if spread <= agree_px:
                    pixels[j, l] = P.mean(0).float()
                    visible[j, l] = True
    return pixels, visible


def test_chained_tracks_agree_with_a_per_track_twin_and_stay_exact():
    from ggpt.sfm.masks import match_masks
    from ggpt.sfm.synthetic import box_room

    room = box_room(5, 48, 36, spread=1.2)
    _, m = match_masks(room.matches)
    # cut the direct links 0 <-> 3 and 0 <-> 4: tracks anchored in 0 must reach 3 and 4 through 1 and 2
    for a, b in [(0, 3), (3, 0), (0, 4), (4, 0)]:
        m[room.matches.pair(a, b)] = False
    dense_warp, m_dense = room.matches.dense()[0], _dense(room.matches, m)
    g = torch.Generator().manual_seed(0)
    pix = torch.stack([torch.randint(0, 48, (300,), generator=g), torch.randint(0, 36, (300,), generator=g)], 1)
    tracks = tracks_from_anchors(room.matches, m, torch.zeros(300, dtype=torch.long), pix)
    chained = chain_tracks(tracks, room.matches, m, hops=1, agree_px=1.5)
    slow_pix, slow_vis = _slow_chain(tracks, dense_warp, m_dense, 1.5)
    assert torch.equal(chained.visible, slow_vis)
    assert torch.allclose(chained.pixels[slow_vis], slow_pix[slow_vis], atol=1e-4)
    gained = chained.visible[:, 3:] & ~tracks.visible[:, 3:]
    assert gained.sum() > 50 and chained.num_views.float().mean() > tracks.num_views.float().mean()
    # exact matches chain to exact observations: the chained pixel is the projection of the anchor's point
    truth = dense_warp[0, :, pix[:, 1], pix[:, 0]].permute(1, 0, 2)  # uncut exact warps 0 -> k
    full = truth[:, 3:][gained]
    err = (chained.pixels[:, 3:][gained] - full).norm(dim=-1)
    assert err.median() < 0.01 and err.max() < 0.25  # bilinear lookups mix two walls near a corner


def test_dlt_tracks_reach_the_partners_partners_through_one_chained_hop():
    from ggpt.sfm.masks import match_masks
    from ggpt.sfm.pipeline import _chain_beyond
    from ggpt.sfm.synthetic import box_room

    room = box_room(5, 48, 36, spread=1.2)
    dense = room.matches.dense()
    keep = [(i, k) for i in range(5) for k in range(5) if i != k and {i, k} not in ({0, 3}, {0, 4})]
    sel = Matches.from_dense(*dense[:3], torch.tensor(keep))  # a pair selection without 0 <-> 3, 0 <-> 4
    _, m = match_masks(sel)
    tr, local = view_tracks(sel, m, 0)
    assert local == [0, 1, 2]
    wide, cols = _chain_beyond(tr, local, sel, m, 1.5)
    assert cols == [0, 1, 2, 3, 4] and torch.equal(wide.visible[:, :3], tr.visible)  # direct ones untouched
    # the twin: the same tracks over all five views, chained with only views 3 and 4 open to new observations
    full = Tracks(torch.full((len(tr), 5, 2), -1.0), torch.zeros(len(tr), 5, dtype=torch.bool), tr.anchor_view,
                  tr.anchor_pixel)
    full.pixels[:, :3], full.visible[:, :3] = tr.pixels, tr.visible
    slow = chain_tracks(full, sel, m, 1, 1.5, targets=torch.tensor([False, False, False, True, True]))
    assert torch.equal(wide.visible, slow.visible) and torch.equal(wide.pixels[wide.visible], slow.pixels[slow.visible])
    gained = wide.visible[:, 3:].sum()
    truth = dense[0][0, 3:, tr.anchor_pixel[:, 1], tr.anchor_pixel[:, 0]].permute(1, 0, 2)  # exact warps 0 -> 3, 4
    err = (wide.pixels[:, 3:][wide.visible[:, 3:]] - truth[wide.visible[:, 3:]]).norm(dim=-1)
    assert gained > 100 and err.median() < 0.01
    # every pair matched: nothing to reach, the tracks come back as they were
    _, m_all = match_masks(room.matches)
    tr_all, local_all = view_tracks(room.matches, m_all, 0)
    same, cols_all = _chain_beyond(tr_all, local_all, room.matches, m_all, 1.5)
    assert same is tr_all and cols_all == local_all


def test_two_chained_hops_reach_a_path_graphs_far_end_like_the_twin():
    from ggpt.sfm.masks import match_masks
    from ggpt.sfm.pipeline import _chain_beyond
    from ggpt.sfm.synthetic import box_room

    room = box_room(5, 48, 36, spread=1.2)
    dense = room.matches.dense()
    keep = [(i, k) for i in range(5) for k in range(5) if abs(i - k) == 1]  # a walk: each view to its neighbours
    sel = Matches.from_dense(*dense[:3], torch.tensor(keep))
    _, m = match_masks(sel)
    tr, local = view_tracks(sel, m, 0)
    assert local == [0, 1]
    one, cols1 = _chain_beyond(tr, local, sel, m, 1.5)
    two, cols2 = _chain_beyond(one, cols1, sel, m, 1.5)
    assert cols1 == [0, 1, 2] and cols2 == [0, 1, 2, 3]
    full = Tracks(torch.full((len(tr), 5, 2), -1.0), torch.zeros(len(tr), 5, dtype=torch.bool), tr.anchor_view,
                  tr.anchor_pixel)
    full.pixels[:, :2], full.visible[:, :2] = tr.pixels, tr.visible
    slow = chain_tracks(full, sel, m, 2, 1.5, targets=torch.tensor([False, False, True, True, False]))
    assert torch.equal(two.visible, slow.visible[:, :4]) and not slow.visible[:, 4].any()
    assert torch.equal(two.pixels[two.visible], slow.pixels[:, :4][slow.visible[:, :4]])
    assert two.visible[:, 3].sum() > 50
