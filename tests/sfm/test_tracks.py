import torch

from ggpt.sfm.tracks import matched_pixels, tracks_from_anchors, view_tracks


def test_tracks_match_a_loop():
    n, h, w = 3, 5, 6
    warp = torch.randn(n, n, h, w, 2) * 10
    mask = torch.rand(n, n, h, w) > 0.5
    views = torch.tensor([0, 1, 2, 2])
    pix = torch.tensor([[0, 0], [5, 4], [3, 2], [1, 3]])
    tr = tracks_from_anchors(warp, mask, views, pix)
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
    tr = view_tracks(torch.zeros(n, n, h, w, 2), mask, 1)
    assert sorted(map(tuple, tr.anchor_pixel.tolist())) == [(1, 0), (3, 2)]
    assert (tr.anchor_view == 1).all()
    assert sorted(tr.num_views.tolist()) == [2, 3]
    assert len(matched_pixels(mask, 1, min_other_views=2)) == 1
