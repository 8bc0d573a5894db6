import pytest
import torch

from ggpt.refine.patches import (Chunk, PatchConfig, SortedPoints, chunk_half_width, chunk_input, crop_chunk,
                                 denormalize, in_cube, inference_chunks, normalize, scene_std, training_chunk)


def _slow_in_cube(points, center, r):
    return torch.tensor([i for i, p in enumerate(points.tolist())
                         if all(abs(p[k] - float(center[k])) <= r for k in range(3))], dtype=torch.long)


def test_scene_std_is_rms_distance_to_centroid():
    pts = torch.tensor([[1.0, 0, 0], [-1.0, 0, 0], [0, 3.0, 0], [0, -3.0, 0]]) + 5.0
    assert scene_std(pts) == pytest.approx(((1 + 1 + 9 + 9) / 4) ** 0.5)
    cfg = PatchConfig()
    assert chunk_half_width(pts, cfg) == pytest.approx(0.2 * 3 * scene_std(pts))


def test_sorted_membership_matches_slow_loop():
    pts = torch.rand(3000, 3) * 4 - 2
    sp = SortedPoints(pts)
    for c, r in ((torch.tensor([0.1, -0.3, 0.5]), 0.7), (pts[17], 0.25), (torch.tensor([5.0, 0, 0]), 1.0)):
        fast = sp.in_cube(c, r)
        assert torch.equal(fast, _slow_in_cube(pts, c, r))
        assert torch.equal(fast, in_cube(pts, c, r).nonzero()[:, 0])


def test_crop_shrinks_by_0_9_until_under_the_cap():
    dense = torch.rand(20000, 3)
    guide = torch.rand(2000, 3)
    cfg = PatchConfig(max_points=3000, min_guidance=10)
    ch = crop_chunk(SortedPoints(dense), SortedPoints(guide), 0, 0.5, cfg)
    assert ch is not None and ch.num_points <= 3000
    k = round(torch.log(torch.tensor(ch.half_width / 0.5)).item() / torch.log(torch.tensor(0.9)).item())
    assert k >= 1 and ch.half_width == pytest.approx(0.5 * 0.9 ** k)
    bigger = SortedPoints(dense).in_cube(guide[0], ch.half_width / 0.9).numel() + \
        SortedPoints(guide).in_cube(guide[0], ch.half_width / 0.9).numel()
    assert bigger > 3000


def test_too_few_guidance_points_skip_the_chunk():
    dense = torch.rand(1000, 3)
    guide = torch.cat([torch.rand(300, 3) * 0.1, torch.tensor([[5.0, 5.0, 5.0]])])
    cfg = PatchConfig(min_guidance=100)
    assert crop_chunk(SortedPoints(dense), SortedPoints(guide), 300, 0.2, cfg) is None
    chunks, covered = inference_chunks(dense, guide, cfg, torch.Generator().manual_seed(0))
    assert chunks and covered[:300].all() and not covered[300]
    assert all(ch.guide_idx.numel() >= 100 for ch in chunks)


def test_inference_chunks_cover_every_guidance_point():
    g = torch.Generator().manual_seed(1)
    guide = torch.rand(5000, 3, generator=g) * torch.tensor([4.0, 2.0, 1.0])
    dense = torch.rand(40000, 3, generator=g) * torch.tensor([4.0, 2.0, 1.0])
    chunks, covered = inference_chunks(dense, guide, PatchConfig(), g)
    assert covered.all()
    hit = torch.zeros(5000, dtype=torch.bool)
    for ch in chunks:
        hit[ch.guide_idx] = True
        assert torch.equal(ch.guide_idx, in_cube(guide, ch.center, ch.half_width).nonzero()[:, 0])
        assert torch.equal(ch.dense_idx, in_cube(dense, ch.center, ch.half_width).nonzero()[:, 0])
    assert hit.all() and 1 < len(chunks) < 500


def test_training_chunk_is_centred_on_a_guidance_point():
    guide = torch.rand(2000, 3)
    ch = training_chunk(torch.rand(5000, 3), guide, PatchConfig(), torch.Generator().manual_seed(3))
    assert ch is not None and torch.equal(ch.center, guide[ch.anchor])
    assert training_chunk(torch.rand(50, 3), torch.rand(50, 3), PatchConfig()) is None


def test_normalisation_round_trip_and_unit_cube():
    ch = Chunk(torch.tensor([1.0, -2.0, 3.0]), 0.5, torch.arange(0), torch.arange(0), 0)
    corners = torch.tensor([[0.5, -2.5, 2.5], [1.5, -1.5, 3.5], [1.0, -2.0, 3.0]])
    assert torch.allclose(normalize(corners, ch), torch.tensor([[0.0, 0, 0], [1, 1, 1], [0.5, 0.5, 0.5]]))
    x = torch.randn(100, 3)
    assert torch.allclose(denormalize(normalize(x, ch), ch), x, atol=1e-6)


def test_chunk_input_layout():
    dense = torch.rand(500, 3)
    links = dense + 0.01
    has = torch.rand(500) < 0.3
    guide = torch.rand(400, 3)
    chunks, _ = inference_chunks(dense, guide, PatchConfig(min_guidance=10), torch.Generator().manual_seed(0))
    inp = chunk_input(chunks[:2], dense, links, has, guide)
    a, b = chunks[0], chunks[1]
    assert inp.offsets.tolist() == [a.num_points, a.num_points + b.num_points]
    nd = a.dense_idx.numel()
    assert torch.allclose(inp.coords[:nd], normalize(dense[a.dense_idx], a))
    assert not inp.is_guidance[:nd].any() and inp.is_guidance[nd:a.num_points].all()
    assert torch.equal(inp.has_link[:nd], has[a.dense_idx]) and not inp.has_link[nd:a.num_points].any()
    assert (inp.link[:nd][~has[a.dense_idx]] == 0).all()
    delta = inp.link[:nd] - inp.coords[:nd]
    assert torch.allclose(delta[has[a.dense_idx]], torch.full((int(has[a.dense_idx].sum()), 3), 0.01 / (2 * a.half_width)),
                          atol=1e-5)


def test_crop_chunk_shrinking_within_the_last_cube_is_the_recomputed_crop():
    """Each shrink step filters the previous cube; the slow twin recomputes every cube from all points."""
    from ggpt.refine.patches import SortedPoints, crop_chunk

    g = torch.Generator().manual_seed(5)
    dense = torch.randn(6000, 3, generator=g)
    guide = torch.randn(1500, 3, generator=g)
    cfg = PatchConfig(max_points=400, min_guidance=10)
    sd, sg = SortedPoints(dense), SortedPoints(guide)
    shrunk = 0
    for anchor in range(0, 1500, 50):
        chunk = crop_chunk(sd, sg, anchor, 1.0, cfg)
        r, c = 1.0, guide[anchor]
        while True:  # the old loop, cubes recomputed from scratch
            gi = in_cube(guide, c, r).nonzero()[:, 0]
            if gi.numel() < cfg.min_guidance:
                expect = None
                break
            di = in_cube(dense, c, r).nonzero()[:, 0]
            if di.numel() + gi.numel() <= cfg.max_points:
                expect = (r, di, gi)
                break
            r *= cfg.shrink
        if expect is None:
            assert chunk is None
            continue
        shrunk += expect[0] < 1.0
        assert chunk.half_width == expect[0]
        assert torch.equal(chunk.dense_idx, expect[1]) and torch.equal(chunk.guide_idx, expect[2])
    assert shrunk > 10
