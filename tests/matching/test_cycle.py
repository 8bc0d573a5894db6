import math

import torch

from ggpt.geometry.camera import pixel_grid
from ggpt.matching.cycle import cycle_error, sample_bilinear
from ggpt.types import Matches


def _bilinear_slow(field, x, y):
    """Per-point bilinear interpolation of field (H, W, C) at (x, y) inside the image."""
    x0, y0 = math.floor(x), math.floor(y)
    x1, y1 = min(x0 + 1, field.shape[1] - 1), min(y0 + 1, field.shape[0] - 1)
    ax, ay = x - x0, y - y0
    return ((1 - ax) * (1 - ay) * field[y0, x0] + ax * (1 - ay) * field[y0, x1]
            + (1 - ax) * ay * field[y1, x0] + ax * ay * field[y1, x1])


def _cycle_slow(warp):
    n, _, h, w, _ = warp.shape
    out = torch.full((n, n, h, w), float("inf"))
    for i in range(n):
        for k in range(n):
            if i == k:
                continue
            for v in range(h):
                for u in range(w):
                    x, y = warp[i, k, v, u].tolist()
                    if 0 <= x <= w - 1 and 0 <= y <= h - 1:
                        back = _bilinear_slow(warp[k, i], x, y)
                        out[i, k, v, u] = (back - torch.tensor([float(u), float(v)])).norm()
    return out


def test_sample_bilinear_matches_per_point_formula():
    field = torch.randn(1, 5, 7, 3)
    pts = torch.tensor([[[[0.0, 0.0], [6.0, 4.0], [2.25, 3.5], [5.9, 0.1]]]])
    vals, inside = sample_bilinear(field, pts)
    assert inside.all()
    for j, (x, y) in enumerate(pts[0, 0].tolist()):
        assert torch.allclose(vals[0, 0, j], _bilinear_slow(field[0], x, y), atol=1e-5)
    _, inside = sample_bilinear(field, torch.tensor([[[[-0.1, 2.0], [6.1, 2.0], [3.0, float("nan")]]]]))
    assert not inside.any()


def test_cycle_error_matches_slow_loop():
    n, h, w = 3, 6, 8
    ys, xs = torch.meshgrid(torch.arange(h, dtype=torch.float32), torch.arange(w, dtype=torch.float32), indexing="ij")
    grid = torch.stack([xs, ys], dim=-1)
    warp = grid + 1.5 * torch.randn(n, n, h, w, 2)  # some land outside the image
    fast = cycle_error(warp)
    slow = _cycle_slow(warp)
    assert torch.equal(torch.isinf(fast), torch.isinf(slow))
    assert torch.isinf(fast).any() and torch.isfinite(fast).any()
    finite = torch.isfinite(slow)
    assert torch.allclose(fast[finite], slow[finite], atol=1e-4)


def test_cycle_error_of_inverse_pair_is_zero_and_diagonal_inf():
    h, w = 10, 12
    ys, xs = torch.meshgrid(torch.arange(h, dtype=torch.float32), torch.arange(w, dtype=torch.float32), indexing="ij")
    grid = torch.stack([xs, ys], dim=-1)
    shift = torch.tensor([2.5, -1.25])
    warp = torch.stack([torch.stack([grid, grid + shift]), torch.stack([grid - shift, grid])])
    err = cycle_error(warp)
    assert torch.isinf(err[0, 0]).all() and torch.isinf(err[1, 1]).all()
    x, y = grid[..., 0] + shift[0], grid[..., 1] + shift[1]
    inside = (x >= 0) & (x <= w - 1) & (y >= 0) & (y <= h - 1)
    assert torch.allclose(err[0, 1][inside], torch.zeros(int(inside.sum())), atol=1e-5)
    assert torch.isinf(err[0, 1][~inside]).all()


def _support_slow(warp, err, tol, cycle_px):
    """Every pair, pixel and third view one at a time (all third views; bilinear lookup by hand)."""
    n, _, h, w, _ = warp.shape
    out = torch.zeros(n, n, h, w, dtype=torch.bool)

    for i in range(n):
        for k in range(n):
            for j in range(n):
                if len({i, j, k}) < 3:
                    continue
                for v in range(h):
                    for u in range(w):
                        x, y = warp[i, j, v, u].tolist()
                        if not err[i, k, v, u] < cycle_px:  # only consistent matches i -> k are judged
                            continue
                        if not (err[i, j, v, u] < cycle_px and 0 <= x <= w - 1 and 0 <= y <= h - 1):
                            continue
                        e_jk = torch.where(err[j, k] < cycle_px, err[j, k], torch.full_like(err[j, k], 1e3))
                        if _bilinear_slow(e_jk[..., None], x, y)[0] >= cycle_px:
                            continue
                        if (_bilinear_slow(warp[j, k], x, y) - warp[i, k, v, u]).norm() < tol:
                            out[i, k, v, u] = True
    return out


def test_transitive_support_matches_the_slow_twin():
    from ggpt.matching.cycle import transitive_support

    torch.manual_seed(3)
    n, h, w = 3, 6, 7
    grid = pixel_grid(h, w)
    shift = torch.tensor([[0.0, 1.0, 2.0], [-1.0, 0.0, 1.0], [-2.0, -1.0, 0.0]])
    warp = grid.expand(n, n, h, w, 2).clone()
    warp[..., 0] += shift[:, :, None, None]
    warp += 0.6 * torch.randn_like(warp)  # some paths agree to 1.5 px, some do not
    warp[0, 2, :2] = 40.0  # outside view 2
    err = cycle_error(warp)
    m = Matches.from_dense(warp, torch.ones(n, n, h, w), err)
    fast = transitive_support(m, tol_px=1.5, max_views=6)
    slow = _support_slow(warp, err, 1.5, 4.0)
    assert torch.equal(fast, slow[m.pairs[:, 0], m.pairs[:, 1]])
    assert fast.any() and (~fast).any()
    two = Matches.from_dense(warp[:2, :2], torch.ones(2, 2, h, w), err[:2, :2])
    assert not transitive_support(two).any()  # two views: no third view


def test_transitive_support_uses_only_matched_third_views():
    """Without the pairs (0, 2), (2, 0) the path 0 -> 2 -> 1 does not exist: the same as a dense set
    where those pairs never agree (their cycle errors are infinite)."""
    from ggpt.matching.cycle import transitive_support

    torch.manual_seed(4)
    n, h, w = 4, 5, 6
    warp = pixel_grid(h, w).expand(n, n, h, w, 2).clone() + 0.3 * torch.randn(n, n, h, w, 2)
    err = cycle_error(warp)
    pairs = torch.tensor([[i, k] for i in range(n) for k in range(n) if i != k and {i, k} != {0, 2}])
    sparse = transitive_support(Matches.from_dense(warp, torch.ones(n, n, h, w), err, pairs))
    cut = err.clone()
    cut[0, 2] = cut[2, 0] = float("inf")
    slow = _support_slow(warp, cut, 1.5, 4.0)
    assert torch.equal(sparse, slow[pairs[:, 0], pairs[:, 1]])
    assert sparse.any()
