"""Fabricated N-view inputs: translated copies of a scene's prior and SfM result."""

import torch

from ggpt.scale.fabricate import repeat_views
from ggpt.sfm.guidance import guidance_maps
from ggpt.sfm.synthetic import box_cameras
from ggpt.types import Prior, SfMResult


def _scene(n: int = 3, h: int = 12, w: int = 16):
    cams = box_cameras(n, w, h, seed=1)
    g = torch.Generator().manual_seed(0)
    points = torch.randn(200, 3, generator=g) * 0.5 + torch.tensor([0.0, 0.0, 3.0])
    obs_point = torch.sort(torch.randint(0, 200, (600,), generator=g)).values
    obs_view = torch.randint(0, n, (600,), generator=g)
    guidance, mask = guidance_maps(points, obs_point, obs_view, cams)
    sfm = SfMResult(cams, points, torch.rand(200, 3, generator=g), obs_point, obs_view, torch.rand(600, 2) * 10,
                    guidance, mask)
    prior = Prior(torch.randn(n, h, w, 3, generator=g), torch.rand(n, h, w, generator=g) + 0.1, cams)
    return prior, sfm


def test_copies_are_translations_that_keep_the_guidance_consistent():
    prior, sfm = _scene()
    big_prior, big = repeat_views(prior, sfm, 7)  # two full copies and one view of the third
    assert len(big_prior) == 7 and len(big.cameras) == 7 and big.guidance.shape[0] == 7
    assert bool((big.obs_point[1:] >= big.obs_point[:-1]).all()) and int(big.obs_view.max()) < 7
    shift = big_prior.points[3] - prior.points[0]
    assert torch.allclose(shift, shift[0, 0].expand_as(shift), atol=1e-5) and float(shift[0, 0, 0]) > 0
    assert torch.equal(big_prior.points[:3], prior.points)
    # the moved cameras see the moved points where the originals saw the originals
    again, mask = guidance_maps(big.points, big.obs_point, big.obs_view, big.cameras)
    assert torch.equal(mask, big.guidance_mask)
    assert torch.allclose(again[mask], big.guidance[mask], atol=1e-4)
    # X_s of the last, partial copy holds only points its one view observes
    last = big.obs_view == 6
    assert int((big.obs_point >= big.obs_point[last].min()).sum()) == int(last.sum())
