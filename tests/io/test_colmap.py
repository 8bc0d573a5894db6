import numpy as np
import pycolmap
import torch

from ggpt.geometry import axis_angle_to_matrix, project
from ggpt.io.colmap import read_colmap, write_colmap
from ggpt.types import Cameras


def test_colmap_roundtrip_at_original_resolution(tmp_path):
    n = 3
    E = torch.eye(4).repeat(n, 1, 1)
    E[:, :3, :3] = axis_angle_to_matrix(torch.randn(n, 3) * 0.2)
    E[:, :3, 3] = torch.randn(n, 3)
    K = torch.tensor([[400.0, 0, 258.0], [0, 405.0, 193.0], [0, 0, 1]]).repeat(n, 1, 1)
    cams = Cameras(E, K, 518, 388)
    pts = torch.randn(20, 3) * 0.5 + torch.tensor([0.0, 0.0, 6.0])
    pix, _ = project(pts[None].expand(n, -1, -1), E, K)
    obs_view = torch.arange(n).repeat_interleave(20)
    obs_point = torch.arange(20).repeat(n)
    write_colmap(tmp_path / "m", cams, ["a.jpg", "b.jpg", "c.jpg"], [(1036, 776)] * n, pts, None, obs_point,
                 obs_view, pix.reshape(-1, 2))
    rec = pycolmap.Reconstruction(str(tmp_path / "m"))
    cam = rec.cameras[1]
    assert (cam.width, cam.height) == (1036, 776)
    # the 0.5 px pixel-centre shift at the boundary: cx_colmap = (cx + 0.5) * 2
    assert np.allclose(cam.params, [800.0, 810.0, (258.0 + 0.5) * 2, (193.0 + 0.5) * 2])
    # COLMAP projects the points where ggpt does (after the shift and the resize)
    img = rec.images[2]
    p2d = np.array([p.xy for p in img.points2D])
    assert np.allclose(p2d, (pix[1].numpy() + 0.5) * 2, atol=1e-3)
    assert rec.num_points3D() == 20
    back, names = read_colmap(tmp_path / "m", width=518)
    assert names == ["a.jpg", "b.jpg", "c.jpg"]
    assert torch.allclose(back.extrinsics, E, atol=1e-5)
    assert torch.allclose(back.intrinsics, K, atol=1e-4)
