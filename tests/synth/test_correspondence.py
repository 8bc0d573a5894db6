"""Ground-truth correspondences: an analytic plane, occlusion, and the i -> k -> i round trip."""

import numpy as np
import torch

from ggpt.geometry.camera import pixel_grid
from ggpt.synth.correspondence import covisibility, gt_correspondences, is_connected
from ggpt.synth.families import make_world
from ggpt.synth.render import Renderer
from ggpt.synth.views import look_at
from ggpt.types import Cameras

W, H = 64, 48
K = torch.tensor([[50.0, 0, 31.5], [0, 50.0, 23.5], [0, 0, 1]])


def _plane_depth(E: torch.Tensor, z0: float) -> torch.Tensor:
    """z-depth of the world plane z = z0 seen by a camera (analytic ray/plane intersection)."""
    R, t = E[:3, :3].double(), E[:3, 3].double()
    c = -R.T @ t
    pix = pixel_grid(H, W, dtype=torch.float64).reshape(-1, 2)
    d = torch.cat([pix, torch.ones(len(pix), 1, dtype=torch.float64)], 1) @ torch.linalg.inv(K.double()).T @ R
    s = (z0 - c[2]) / d[:, 2]
    return s.reshape(H, W).float()


def test_plane_matches_homography():
    Ei = torch.tensor(look_at(np.array([0.0, -0.2, 3.0]), np.array([0.0, 0.0, 0.0])), dtype=torch.float32)
    Ek = torch.tensor(look_at(np.array([0.6, 0.1, 2.8]), np.array([0.1, 0.0, 0.0])), dtype=torch.float32)
    di, dk = _plane_depth(Ei, 0.0), _plane_depth(Ek, 0.0)
    uv, cov = gt_correspondences(di, dk, (Ei, K), (Ek, K))
    # the plane z = 0 induces the homography H = K [r1 r2 t] (world (X, Y, 1)) between the views
    def hom(E):
        return K.double() @ torch.stack([E[:3, 0], E[:3, 1], E[:3, 3]], 1).double()
    Hik = hom(Ek) @ torch.linalg.inv(hom(Ei))
    pix = torch.cat([pixel_grid(H, W, dtype=torch.float64), torch.ones(H, W, 1, dtype=torch.float64)], -1)
    q = pix @ Hik.T
    expected = (q[..., :2] / q[..., 2:]).float()
    assert cov.float().mean() > 0.5
    torch.testing.assert_close(uv[cov], expected[cov], atol=2e-3, rtol=0)


def test_occluded_pixels_are_not_covisible():
    Ei = torch.tensor(look_at(np.array([0.0, -0.2, 3.0]), np.array([0.0, 0.0, 0.0])), dtype=torch.float32)
    di = _plane_depth(Ei, 0.0)
    occluder = di * 0.5  # view k (same camera) sees something in front of everything
    _, cov = gt_correspondences(di, occluder, (Ei, K), (Ei, K))
    assert not cov.any()
    _, cov_self = gt_correspondences(di, di, (Ei, K), (Ei, K))
    assert cov_self.all()


def _bilinear(field: torch.Tensor, xy: torch.Tensor) -> torch.Tensor:
    x0, y0 = xy[:, 0].floor().long(), xy[:, 1].floor().long()
    fx, fy = (xy[:, 0] - x0)[:, None], (xy[:, 1] - y0)[:, None]
    f = lambda y, x: field[y.clamp(0, field.shape[0] - 1), x.clamp(0, field.shape[1] - 1)]
    return (f(y0, x0) * (1 - fx) * (1 - fy) + f(y0, x0 + 1) * fx * (1 - fy) + f(y0 + 1, x0) * (1 - fx) * fy
            + f(y0 + 1, x0 + 1) * fx * fy)


def test_round_trip_in_rendered_room():
    world = make_world("indoor", 5)
    r = Renderer(world)
    Wr, Dr, _ = world.meta["size"]
    Ei = look_at(np.array([Wr * 0.3, Dr * 0.25, 1.5]), np.array([Wr * 0.6, Dr * 0.8, 0.8]))
    Ek = look_at(np.array([Wr * 0.4, Dr * 0.3, 1.4]), np.array([Wr * 0.55, Dr * 0.8, 0.9]))
    Kn = K.numpy().astype(np.float64)
    di, dk = (torch.from_numpy(r.depth(E, Kn, W, H)) for E in (Ei, Ek))
    ci = (torch.tensor(Ei, dtype=torch.float32), K)
    ck = (torch.tensor(Ek, dtype=torch.float32), K)
    uv_ik, cov_ik = gt_correspondences(di, dk, ci, ck)
    uv_ki, cov_ki = gt_correspondences(dk, di, ck, ci)
    assert cov_ik.float().mean() > 0.3
    src = pixel_grid(H, W)[cov_ik]
    p = uv_ik[cov_ik]
    # use only samples whose 4 neighbours in k are co-visible and on one surface (smooth warp there)
    x0, y0 = p[:, 0].floor().long().clamp(0, W - 2), p[:, 1].floor().long().clamp(0, H - 2)
    nb = torch.stack([cov_ki[y0, x0], cov_ki[y0, x0 + 1], cov_ki[y0 + 1, x0], cov_ki[y0 + 1, x0 + 1]]).all(0)
    dn = torch.stack([dk[y0, x0], dk[y0, x0 + 1], dk[y0 + 1, x0], dk[y0 + 1, x0 + 1]])
    smooth = nb & (dn.max(0).values / dn.min(0).values.clamp_min(1e-6) < 1.05)
    assert smooth.float().mean() > 0.5
    back = _bilinear(torch.nan_to_num(uv_ki), p[smooth])
    err = (back - src[smooth]).norm(dim=-1)
    assert err.max() < 0.5, f"round trip error {err.max():.3f} px"


def test_covisibility_and_connectivity():
    Ei = torch.tensor(look_at(np.array([0.0, -0.2, 3.0]), np.array([0.0, 0.0, 0.0])), dtype=torch.float32)
    Ek = torch.tensor(look_at(np.array([0.5, 0.0, 3.0]), np.array([0.2, 0.0, 0.0])), dtype=torch.float32)
    El = torch.tensor(look_at(np.array([30.0, 0.0, 3.0]), np.array([30.0, 0.1, 0.0])), dtype=torch.float32)
    E = torch.stack([Ei, Ek, El])
    d = torch.stack([_plane_depth(e, 0.0) for e in E])
    cams = Cameras(E, K.expand(3, 3, 3).clone(), W, H)
    ov = covisibility(d, cams, stride=2)
    assert ov[0, 1] > 0.5 and ov[0, 2] == 0 and ov[2, 0] == 0
    assert not is_connected(ov > 0.1)
    assert is_connected(ov[:2, :2] > 0.1)
