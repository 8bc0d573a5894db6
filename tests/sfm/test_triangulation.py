import math

import numpy as np
import pytest
import torch

from ggpt.sfm.synthetic import box_cameras
from ggpt.sfm.triangulation import (
    DLTConfig,
    decompose_projection,
    epipolar_errors,
    filter_points,
    fundamental_matrices,
    has_triangulation_angle,
    max_triangulation_angle,
    triangulate_dlt,
)
from ggpt.types import Cameras


def _scene(m=500, n=5, noise=0.0, seed=0):
    cams = box_cameras(n, 64, 48, spread=1.0, seed=seed)
    g = torch.Generator().manual_seed(seed)
    X = (torch.rand(m, 3, generator=g) - 0.5) * torch.tensor([2.0, 1.5, 1.0]) + torch.tensor([0.0, 0.0, 3.0])
    P = cams.proj.double()
    p = torch.einsum("nij,mj->mni", P, torch.cat([X.double(), torch.ones(m, 1, dtype=torch.float64)], 1))
    uv = p[..., :2] / p[..., 2:]
    uv = uv + noise * torch.randn(uv.shape, generator=g, dtype=torch.float64)
    visible = torch.rand(m, n, generator=g) < 0.7
    return cams, X, uv.float(), visible


def _normalised_rows(uv, visible, P):
    """(M, 2N, 4) DLT rows x e3 - e1, y e3 - e2 in normalised coordinates (K^-1 applied), masked."""
    K, E = decompose_projection(P.double())
    xn = torch.einsum("nij,mnj->mni", torch.linalg.inv(K), torch.cat([uv.double(), torch.ones_like(uv[..., :1]).double()], -1))
    r1 = xn[..., 0:1] * E[None, :, 2] - E[None, :, 0]
    r2 = xn[..., 1:2] * E[None, :, 2] - E[None, :, 1]
    w = visible.double()[..., None]
    return torch.cat([r1 * w, r2 * w], dim=1)


def dlt_eigh(uv, visible, P):
    """The slow twin: smallest eigenvector of the summed 4x4 AᵀA (homogeneous DLT)."""
    A = _normalised_rows(uv, visible, P)
    _, vecs = torch.linalg.eigh(A.transpose(1, 2) @ A)
    Xh = vecs[..., 0]
    return Xh[:, :3] / Xh[:, 3:]


def dlt_lstsq(uv, visible, P):
    """The obvious twin: per point, least squares of the inhomogeneous system A[:, :3] X = -A[:, 3]."""
    A = _normalised_rows(uv, visible, P).numpy()
    return torch.tensor(np.stack([np.linalg.lstsq(a[:, :3], -a[:, 3], rcond=None)[0] for a in A]))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_noise_free_dlt_recovers_points(dtype):
    cams, X, uv, visible = _scene()
    ok = visible.sum(1) >= 2
    Y = triangulate_dlt(uv, visible, cams.proj, dtype=dtype)
    assert (Y[ok] - X[ok]).abs().max() < 1e-4
    assert torch.isnan(Y[~ok]).all() and (~ok).any()


def test_fast_path_agrees_with_lstsq_and_eigh():
    cams, X, uv, visible = _scene(m=1000, noise=0.3)
    ok = visible.sum(1) >= 2
    ref = dlt_lstsq(uv[ok], visible[ok], cams.proj)
    for dtype, tol in [(torch.float64, 1e-6), (torch.float32, 1e-4)]:
        fast = triangulate_dlt(uv, visible, cams.proj, dtype=dtype, chunk_size=97)  # several chunks
        assert (fast[ok].double() - ref).abs().max() < tol
    # the homogeneous DLT (eigh) is a different estimator: close, and no more accurate
    eig = dlt_eigh(uv[ok], visible[ok], cams.proj)
    err_fast = (ref - X[ok].double()).norm(dim=1).median()
    err_eig = (eig - X[ok].double()).norm(dim=1).median()
    assert (ref - eig).norm(dim=1).median() < 0.2 * err_eig
    assert err_fast < 1.05 * err_eig


def test_decompose_projection_recovers_intrinsics_and_pose():
    cams = box_cameras(3, 64, 48, seed=2)
    K, E = decompose_projection(3.0 * cams.proj.double())  # any scale of P
    assert torch.allclose(K, cams.intrinsics.double(), atol=1e-5)
    assert torch.allclose(E / E[:, 2:3, :3].norm(dim=-1, keepdim=True), cams.extrinsics[:, :3].double(), atol=1e-6)


def test_max_triangulation_angle_matches_a_loop():
    centres = torch.tensor([[0.0, 0, 0], [1.0, 0, 0], [0.0, 1, 0], [-1.0, 0, 0]])
    X = torch.tensor([[0.0, 0, 2], [3.0, 1, 5], [0.0, 0, 1]])
    visible = torch.tensor([[True, True, True, True], [True, False, True, True], [True, False, False, True]])
    got = max_triangulation_angle(X, visible, centres)
    for m in range(3):
        best = 0.0
        for a in range(4):
            for b in range(4):
                if visible[m, a] and visible[m, b]:
                    ra, rb = X[m] - centres[a], X[m] - centres[b]
                    cos = float(ra.double() @ rb.double() / ra.double().norm() / rb.double().norm())
                    best = max(best, math.degrees(math.acos(max(-1.0, min(1.0, cos)))))
        assert got[m] == pytest.approx(best, abs=1e-3)
    assert got[2] == pytest.approx(45.0, abs=1e-3)


def test_angle_test_agrees_with_the_pairwise_maximum():
    g = torch.Generator().manual_seed(0)
    centres = torch.randn(6, 3, generator=g) * 0.3
    X = torch.randn(3000, 3, generator=g) * torch.tensor([1.0, 1.0, 3.0]) + torch.tensor([0.0, 0.0, 6.0])
    visible = torch.rand(3000, 6, generator=g) < 0.5
    anchor = torch.randint(0, 6, (3000,), generator=g)
    visible[torch.arange(3000), anchor] = True
    for deg in [1.0, 3.0, 6.0]:
        expect = max_triangulation_angle(X, visible, centres) >= deg
        assert 0 < expect.sum() < len(expect)
        assert torch.equal(has_triangulation_angle(X, visible, centres, anchor, deg), expect)


def test_epipolar_errors_zero_for_exact_and_known_for_offset():
    cams, X, uv, visible = _scene(m=50)
    F = fundamental_matrices(cams)
    anchor = torch.zeros(50, dtype=torch.long)
    visible[:, 0] = True
    d = epipolar_errors(uv, visible, anchor, F)
    assert d.max() < 1e-2
    # move view 1's observation by 3 px along the normal of its epipolar line: error 3 px
    xh = torch.cat([uv[:, 0], torch.ones(50, 1)], 1).double()
    line = xh @ F[0, 1].T
    normal = line[:, :2] / line[:, :2].norm(dim=1, keepdim=True)
    moved = uv.clone()
    moved[:, 1] += 3.0 * normal.float()
    d = epipolar_errors(moved, visible, anchor, F)
    assert torch.allclose(d[visible[:, 1], 1], torch.full_like(d[visible[:, 1], 1], 3.0), atol=1e-2)


def test_filters_drop_the_right_points():
    cams = box_cameras(3, 64, 48, spread=1.0, seed=4)
    cfg = DLTConfig()
    n = len(cams)
    X = torch.tensor([[0.0, 0.0, 3.0]] * 5)
    P = cams.proj.double()
    p = torch.einsum("nij,mj->mni", P, torch.cat([X.double(), torch.ones(5, 1, dtype=torch.float64)], 1))
    uv = (p[..., :2] / p[..., 2:]).float()
    visible = torch.ones(5, n, dtype=torch.bool)
    anchor = torch.zeros(5, dtype=torch.long)
    # 0: good. 1: one observation 6 px off, along its epipolar line from the anchor (reprojection only)
    F = fundamental_matrices(cams)
    line = torch.cat([uv[1, 0], torch.ones(1)]).double() @ F[0, 1].T
    along = torch.tensor([-line[1], line[0]]) / line[:2].norm()
    uv[1, 1] += 12.0 * along.float()
    # 2: a point far away: tiny triangulation angle
    X[2] = torch.tensor([0.0, 0.0, 300.0])
    p2 = torch.einsum("nij,j->ni", P, torch.tensor([0.0, 0.0, 300.0, 1.0], dtype=torch.float64))
    uv[2] = (p2[:, :2] / p2[:, 2:]).float()
    # 3: behind the cameras
    X[3] = torch.tensor([0.0, 0.0, -3.0])
    # 4: NaN
    X[4] = float("nan")
    keep = filter_points(X, uv, visible, anchor, cams, cfg)
    assert keep.tolist() == [True, False, False, False, False]
    epi = epipolar_errors(uv, visible, anchor, F)
    assert epi[1].max() < 0.1  # row 1 was dropped by reprojection, not the epipolar test
    # an observation off its epipolar line is dropped even when the point reprojects (loose reprojection)
    uv2 = uv[:1].clone()
    normal = line[:2] / line[:2].norm()
    uv2[0, 1] += 5.0 * normal.float()
    loose = DLTConfig(max_reproj_px=100.0)
    assert not filter_points(X[:1], uv2, visible[:1], anchor[:1], cams, loose)[0]
    assert filter_points(X[:1], uv2, visible[:1], anchor[:1], cams, DLTConfig(max_reproj_px=100.0, max_epipolar_px=6.0))[0]


def test_identical_cameras_give_nan_or_dropped_never_kept():
    cams = box_cameras(2, 64, 48, seed=5)
    same = Cameras(cams.extrinsics[[0, 0]], cams.intrinsics[[0, 0]], 64, 48)
    uv = torch.tensor([[[30.0, 20.0], [30.2, 20.1]], [[10.0, 5.0], [10.0, 5.0]]])
    visible = torch.ones(2, 2, dtype=torch.bool)
    X = triangulate_dlt(uv, visible, same.proj)
    keep = filter_points(X, uv, visible, torch.zeros(2, dtype=torch.long), same)
    assert not keep.any()
    assert torch.isfinite(fundamental_matrices(same)).all()
