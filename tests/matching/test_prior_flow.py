import torch

from ggpt.geometry.camera import pixel_grid
from ggpt.matching.prior_flow import prior_warps


def test_prior_warps_of_a_plane_are_the_known_shifts(plane):
    views, prior, _, shift = plane(prior_offset=0.0)
    warp, visible = prior_warps(prior, 1)
    grid = pixel_grid(views.height, views.width)
    for k in range(len(views)):
        assert torch.allclose(warp[k], grid + torch.stack([shift[1, k], torch.tensor(0.0)]), atol=1e-3)
    x = grid[..., 0] + shift[1, 0]
    assert torch.equal(visible[0], x <= views.width - 0.5)
    assert visible[1].all()


def test_points_behind_a_camera_are_not_visible(plane):
    _, prior, _, _ = plane()
    prior.cameras.extrinsics[2, :3, :3] = torch.diag(torch.tensor([-1.0, 1.0, -1.0]))  # turned around
    _, visible = prior_warps(prior, 0)
    assert not visible[2].any()
