import torch

from ggpt.sfm.guidance import guidance_maps, link_pixels
from ggpt.sfm.synthetic import box_cameras


def test_guidance_matches_a_loop():
    cams = box_cameras(3, 16, 12, seed=3)
    points = torch.randn(40, 3) * 0.5 + torch.tensor([0.0, 0.0, 3.0])
    points[0] = torch.tensor([0.0, 0.0, -5.0])  # behind every camera: never linked
    obs_point = torch.randint(0, 40, (150,))
    obs_view = torch.randint(0, 3, (150,))
    guidance, mask = guidance_maps(points, obs_point, obs_view, cams)

    total = torch.zeros(3, 12, 16, 3, dtype=torch.float64)
    count = torch.zeros(3, 12, 16)
    for p, i in zip(obs_point.tolist(), obs_view.tolist()):
        X = points[p].double()
        x = cams.intrinsics[i].double() @ (cams.R[i].double() @ X + cams.t[i].double())
        if x[2] <= 0:
            continue
        u, v = int(torch.round(x[0] / x[2])), int(torch.round(x[1] / x[2]))
        if 0 <= u < 16 and 0 <= v < 12:
            total[i, v, u] += X
            count[i, v, u] += 1
    expect_mask = count > 0
    assert expect_mask.any()
    assert torch.equal(mask, expect_mask)
    assert torch.allclose(guidance[mask].double(), total[mask] / count[mask][:, None], atol=1e-5)
    assert (guidance[~mask] == 0).all()


def test_link_pixels_does_not_depend_on_the_order_of_observations():
    cams = box_cameras(3, 16, 12, seed=3)
    points = torch.randn(30, 3) * 0.5 + torch.tensor([0.0, 0.0, 3.0])
    obs_point = torch.randint(0, 30, (100,))
    obs_view = torch.randint(0, 3, (100,))
    order = torch.argsort(obs_point)
    px, inside = link_pixels(points, obs_point, obs_view, cams)
    px_sorted, inside_sorted = link_pixels(points, obs_point[order], obs_view[order], cams)
    assert torch.equal(px[order], px_sorted) and torch.equal(inside[order], inside_sorted)
