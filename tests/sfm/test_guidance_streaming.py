"""Guidance maps streamed in blocks of points give the same maps, bit for bit, as one block."""

import pytest
import torch

from ggpt.sfm import guidance
from ggpt.sfm.synthetic import box_cameras


@pytest.mark.parametrize("sorted_obs", [True, False])
def test_blocks_of_points_give_the_maps_of_one_block(monkeypatch, sorted_obs):
    cams = box_cameras(4, 40, 30, seed=2)
    g = torch.Generator().manual_seed(1)
    points = torch.randn(3000, 3, generator=g) * 0.5 + torch.tensor([0.0, 0.0, 3.0])
    obs_point = torch.randint(0, 3000, (12000,), generator=g)
    obs_view = torch.randint(0, 4, (12000,), generator=g)
    if sorted_obs:
        obs_point = torch.sort(obs_point).values
    one_block, one_mask = guidance.guidance_maps(points, obs_point, obs_view, cams)
    px_one, in_one = guidance.link_pixels(points, obs_point, obs_view, cams)
    monkeypatch.setattr(guidance, "GEMM_FLOATS", 3 * 4 * 97)  # 97 points a block: 31 blocks, some empty
    blocks, mask = guidance.guidance_maps(points, obs_point, obs_view, cams)
    px, inside = guidance.link_pixels(points, obs_point, obs_view, cams)
    assert one_mask.sum() > 1000
    assert torch.equal(mask, one_mask) and torch.equal(blocks, one_block)
    assert torch.equal(px, px_one) and torch.equal(inside, in_one)


def test_guidance_without_observations_is_empty():
    cams = box_cameras(2, 8, 6, seed=0)
    g, m = guidance.guidance_maps(torch.zeros(0, 3), torch.zeros(0, dtype=torch.long),
                                  torch.zeros(0, dtype=torch.long), cams)
    assert g.shape == (2, 6, 8, 3) and not m.any() and (g == 0).all()
