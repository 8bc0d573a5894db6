import torch

from ggpt.refine.upsample import joint_bilateral_upsample


def test_joint_bilateral_upsample_keeps_coarse_samples_and_respects_depth_edges():
    H, W = 8, 10
    pts = torch.zeros(H, W, 3)
    pts[:, 5:, 2] = 1.0  # a depth step between columns 4 and 5
    vals = torch.where(torch.arange(W)[None, :, None] >= 5, 1.0, 0.0).expand(H, W, 1)
    coarse_v, coarse_p = vals[::2, ::2], pts[::2, ::2]
    up = joint_bilateral_upsample(coarse_v, coarse_p, pts, 2, sigma=0.05)
    assert torch.equal(up[::2, ::2], coarse_v)
    assert torch.allclose(up, vals, atol=1e-4)


def test_joint_bilateral_upsample_matches_a_per_pixel_loop():
    g = torch.Generator().manual_seed(0)
    H, W, s, sigma = 7, 9, 2, 0.3
    pts = torch.rand(H, W, 3, generator=g)
    cp = pts[::s, ::s]
    vals = torch.rand(*cp.shape[:2], 2, generator=g)
    up = joint_bilateral_upsample(vals, cp, pts, s, sigma)
    hc, wc = cp.shape[:2]
    for y in range(H):
        for x in range(W):
            y0, x0 = min(y // s, hc - 1), min(x // s, wc - 1)
            fy, fx = y / s - y0, x / s - x0
            num, den = torch.zeros(2), 0.0
            for yy, xx, wb in ((y0, x0, (1 - fy) * (1 - fx)), (y0, min(x0 + 1, wc - 1), (1 - fy) * fx),
                               (min(y0 + 1, hc - 1), x0, fy * (1 - fx)), (min(y0 + 1, hc - 1), min(x0 + 1, wc - 1), fy * fx)):
                wr = float(torch.exp(-0.5 * ((pts[y, x] - cp[yy, xx]).pow(2).sum() / sigma ** 2))) + 1e-6
                num += wb * wr * vals[yy, xx]
                den += wb * wr
            assert torch.allclose(up[y, x], num / den, atol=1e-5)
