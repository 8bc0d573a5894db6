import math

import torch

from ggpt.matching.cycle import cycle_error, sample_bilinear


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
