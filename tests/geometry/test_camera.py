import torch

from ggpt.geometry import (axis_angle_to_matrix, depth_to_world, invert_extrinsics, pixel_grid, project,
                           relative_pose, scale_intrinsics, transform_points, unproject)


def random_cameras(n: int) -> tuple[torch.Tensor, torch.Tensor]:
    E = torch.eye(4).repeat(n, 1, 1)
    E[:, :3, :3] = axis_angle_to_matrix(torch.randn(n, 3) * 0.3)
    E[:, :3, 3] = torch.randn(n, 3)
    K = torch.tensor([[300.0, 0.0, 100.0], [0.0, 310.0, 80.0], [0.0, 0.0, 1.0]]).repeat(n, 1, 1)
    return E, K


def test_project_after_unproject_is_identity():
    E, K = random_cameras(3)
    pix = torch.rand(3, 500, 2) * torch.tensor([200.0, 160.0])
    depth = torch.rand(3, 500) * 5 + 0.5
    world = unproject(pix, depth, E, K)
    pix2, z = project(world, E, K)
    assert torch.allclose(pix2, pix, atol=1e-3)
    assert torch.allclose(z, depth, atol=1e-4)


def test_project_matches_hand_computation():
    E = torch.eye(4)[None]
    K = torch.tensor([[[100.0, 0.0, 50.0], [0.0, 200.0, 40.0], [0.0, 0.0, 1.0]]])
    pix, z = project(torch.tensor([[[1.0, 2.0, 4.0]]]), E, K)
    assert torch.allclose(pix, torch.tensor([[[50 + 100 * 0.25, 40 + 200 * 0.5]]]))
    assert torch.allclose(z, torch.tensor([[4.0]]))


def test_invert_extrinsics_and_relative_pose():
    E, _ = random_cameras(4)
    assert torch.allclose(invert_extrinsics(E) @ E, torch.eye(4).expand(4, 4, 4), atol=1e-5)
    rel = relative_pose(E)
    x = torch.randn(10, 3)
    cam0 = transform_points(E[0], x)
    cam2 = transform_points(E[2], x)
    assert torch.allclose(transform_points(rel[0, 2], cam0), cam2, atol=1e-5)


def test_depth_to_world_lies_on_pixel_rays():
    E, K = random_cameras(2)
    depth = torch.rand(2, 8, 10) + 1
    pts = depth_to_world(depth, E, K)
    pix, z = project(pts.reshape(2, -1, 3), E, K)
    assert torch.allclose(pix, pixel_grid(8, 10).reshape(1, -1, 2).expand(2, -1, -1), atol=1e-3)
    assert torch.allclose(z, depth.reshape(2, -1), atol=1e-5)


def test_scale_intrinsics_keeps_pixel_centres():
    # a 4-pixel-wide image halved to 2 pixels: the centre of the image stays the centre
    K = torch.tensor([[10.0, 0.0, 1.5], [0.0, 10.0, 1.5], [0.0, 0.0, 1.0]])
    K2 = scale_intrinsics(K, 0.5, 0.5)
    assert torch.allclose(K2[:2, 2], torch.tensor([0.5, 0.5]))
    assert torch.allclose(K2[0, 0], torch.tensor(5.0))
