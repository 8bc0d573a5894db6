"""Batched multi-view DLT triangulation and the filters that follow it (paper Sec. 3.1, Supp. C.1).

The fast path solves the inhomogeneous DLT (X̃ = [X, 1]) in normalised image coordinates
(K^-1 applied) through its 3x3 normal equations, in closed form: the 4x4 Σ AᵀA of every track
is one matrix product of per-observation features [x² + y², -x, -y, 1] with per-view bases,
and the 3x3 system is solved by its adjugate, followed by one step of iterative refinement that
recovers the digits float32 normal equations lose. No batched LAPACK on tiny matrices (which is
slow on CPUs); everything is elementwise or a GEMM, on whatever device the tensors are.
The smallest eigenvector of Σ AᵀA (``eigh``) is the slow reference twin in the tests.

The triangulation-angle filter keeps a point when the *largest* angle between the rays of any
two of its observing views reaches 3°. The paper says "maximal triangulation angle below 3°"
(Sec. 4) and "minimal triangulation angle below 3°" (Supp. C.1); the reading that makes both
agree is COLMAP's: a point needs at least one well-separated pair of views. Requiring every pair
to be 3° apart would drop nearly all points seen by neighbouring frames of a video, whose depth is
still fixed by the wide pairs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from ggpt.types import Cameras, ValidationError

# upper triangle of a symmetric 4x4, row-major: (0,0) (0,1) (0,2) (0,3) (1,1) (1,2) (1,3) (2,2) (2,3) (3,3)
_TRIU_R, _TRIU_C = torch.triu_indices(4, 4)


@dataclass
class DLTConfig:
    """Triangulation and its filters; defaults are the paper's."""

    max_reproj_px: float = 4.0  # ε_reproj: drop points whose largest reprojection error is above this
    min_angle_deg: float = 3.0  # drop points whose largest pairwise triangulation angle is below this
    max_epipolar_px: float = 4.0  # drop tracks with an observation this far from the anchor's epipolar line
    chunk_size: int = 1 << 13  # tracks per batch (bounds memory and stays in cache; see triangulate_dlt)
    # with pair selection an anchor's tracks also reach its partners' partners (hops agreeing to
    # chain_agree_px), for the wider baselines selection left out; 0: off (docs/decisions.md#chained-tracks)
    chain_hops: int = 1
    chain_agree_px: float = 1.5


def decompose_projection(proj: Tensor) -> tuple[Tensor, Tensor]:
    """Split projection matrices into intrinsics and normalised cameras, P = K @ E.

    Args:
        proj: (N, 3, 4).
    Returns:
        K (N, 3, 3) upper triangular with positive diagonal and K[2, 2] = 1, and E (N, 3, 4)
        = K^-1 P (E[:, :, :3] a rotation when P is a metric camera).
    """
    M = proj[:, :, :3]
    flip = torch.flip(torch.eye(3, dtype=proj.dtype, device=proj.device), [0])
    _, r = torch.linalg.qr((flip @ M).transpose(1, 2))  # RQ decomposition of M via QR of (J M)^T
    K = flip @ r.transpose(1, 2) @ flip
    signs = torch.sign(torch.diagonal(K, dim1=1, dim2=2))
    signs = torch.where(signs == 0, torch.ones_like(signs), signs)
    K = K * signs[:, None, :]
    K = K / K[:, 2:3, 2:3]
    return K, torch.linalg.solve(K, proj)


def _world_normaliser(E: Tensor) -> tuple[Tensor, Tensor]:
    """Centre c (mean camera centre) and scale s (mean centre distance) that condition the system."""
    R, t = E[:, :, :3], E[:, :, 3]
    centres = -torch.linalg.solve(R, t[..., None])[..., 0]
    c = centres.mean(0)
    s = (centres - c).norm(dim=1).mean()
    s = torch.where(s > 1e-12, s, torch.ones_like(s))
    return c, s


def triangulate_dlt(tracks: Tensor, visible: Tensor, proj: Tensor, chunk_size: int = 1 << 13,
                    dtype: torch.dtype = torch.float32) -> Tensor:
    """Multi-view DLT for many tracks at once.

    Args:
        tracks: (M, N, 2) pixel observations of M tracks in N views.
        visible: (M, N) bool, which observations exist.
        proj: (N, 3, 4) projection matrices K @ [R | t].
        chunk_size: tracks per batch (8192 keeps the (4N, B) work arrays in cache;
            docs/decisions.md#dlt-chunk-size).
        dtype: precision of the solve. float32 (default) is accurate to ~1e-6 of the scene size for
            rays >= 1 degree apart and returns NaN below about 1 degree (points the angle filter drops
            anyway); use float64 for narrower baselines. The result has the dtype of ``tracks``.
    Returns:
        (M, 3) points; rows with fewer than two observations or a singular system are NaN.
    """
    m, n, _ = tracks.shape
    if visible.shape != (m, n) or proj.shape != (n, 3, 4):
        raise ValidationError(f"triangulate_dlt: expected tracks (M, N, 2), visible (M, N), proj (N, 3, 4); got "
                         f"{tuple(tracks.shape)}, {tuple(visible.shape)}, {tuple(proj.shape)}")
    K, E = decompose_projection(proj.double())  # the per-view set-up is tiny: always in float64
    c, s = _world_normaliser(E)
    T = torch.eye(4, dtype=E.dtype, device=E.device)
    T[:3, :3] *= s
    T[:3, 3] = c
    E = E @ T  # cameras of the normalised world X' = (X - c) / s
    sign = torch.tensor([1.0, -1.0, -1.0, 1.0], dtype=E.dtype, device=E.device)[:, None]
    # (10, 4N) upper-triangle rows, for the features [x² + y², x, y, 1] (the minus signs live here)
    basis = (_view_bases(E) * sign).permute(2, 1, 0).reshape(10, 4 * n).to(dtype)
    # (3, 3N): g = Σ (x b1 + y b2) e3 - b1 e1 - b2 e2 for the refinement step, feature-major like ``feats``
    rhs_basis = (E[:, [2, 0, 1], :3] * sign[:3]).permute(2, 1, 0).reshape(3, 3 * n).to(dtype)
    Kinv = torch.linalg.inv(K)[:, :2, :, None].to(dtype)  # (N, 2, 3, 1); K^-1 is affine in (x, y)
    c, s = c.to(dtype), s.to(dtype)
    E_rows = E.permute(1, 0, 2).reshape(3 * n, 4).to(dtype)  # (3N, 4): row r * N + v is row r of view v
    out = torch.empty(m, 3, dtype=tracks.dtype, device=tracks.device)
    flat = tracks.reshape(m, 2 * n)
    for a in range(0, m, chunk_size):
        b = min(a + chunk_size, m)
        # component-major layouts (2, N, B) and (N, B), transposed a cache-sized chunk at a time:
        # every elementwise op below runs on contiguous rows
        uv = flat[a:b].T.to(dtype).contiguous().reshape(n, 2, b - a).transpose(0, 1)
        w = visible[a:b].to(dtype).T.contiguous()
        x = Kinv[:, 0, 0] * uv[0] + Kinv[:, 0, 1] * uv[1] + Kinv[:, 0, 2]
        y = Kinv[:, 1, 1] * uv[1] + Kinv[:, 1, 2]
        wx, wy = w * x, w * y
        feats = torch.stack([wx * x + wy * y, wx, wy, w]).reshape(4 * n, b - a)  # (4N, B); signs are in ``basis``
        ata = basis @ feats  # (10, B): upper triangle of Σ AᵀA for every track
        adj, det = _adjugate(ata)
        X = -_apply(adj, det, ata[[3, 6, 8]])  # (3, B)
        # one step of iterative refinement: the rows' values at X (small residuals, computed directly rather
        # than as a difference of large sums) recover the digits the normal equations lose in float32
        q = torch.addmm(E_rows[:, 3:], E_rows[:, :3], X).reshape(3, n, b - a)  # (3, N, B)
        b1, b2 = x * q[2] - q[0], y * q[2] - q[1]  # (N, B)
        h = torch.stack([wx * b1 + wy * b2, w * b1, w * b2]).reshape(3 * n, b - a)  # signs in ``rhs_basis``
        X = X - _apply(adj, det, rhs_basis @ h)
        X = torch.where(w.sum(0) >= 2, X, torch.full_like(X, torch.nan))
        out[a:b] = (X.T * s + c).to(tracks.dtype)
    return out


def _view_bases(E: Tensor) -> Tensor:
    """(N, 4, 10) per-view 4x4 outer products (upper triangles) that Σ AᵀA is built from.

    For an observation (x, y) in normalised coordinates, the two DLT rows are x e3 - e1 and
    y e3 - e2, and their AᵀA is (x² + y²) e3e3ᵀ - x (e1e3ᵀ + e3e1ᵀ) - y (e2e3ᵀ + e3e2ᵀ) + e1e1ᵀ + e2e2ᵀ.
    """
    e1, e2, e3 = E[:, 0], E[:, 1], E[:, 2]

    def outer(a: Tensor, b: Tensor) -> Tensor:
        return a[:, :, None] * b[:, None, :]

    mats = torch.stack([outer(e3, e3), outer(e1, e3) + outer(e3, e1), outer(e2, e3) + outer(e3, e2),
                        outer(e1, e1) + outer(e2, e2)], dim=1)  # (N, 4, 4, 4)
    return mats[:, :, _TRIU_R, _TRIU_C]


def _adjugate(ata: Tensor) -> tuple[Tensor, Tensor]:
    """Adjugate and determinant of the top-left 3x3 S of each 4x4 (upper triangles, (10, B)).

    Returns:
        adj (6, B) (upper triangle of the symmetric adjugate) and det (B,), NaN where S is singular
        to working precision.
    """
    a, b, c, _, d, e, _, f, _, _ = ata
    adj = torch.stack([d * f - e * e, c * e - b * f, b * e - c * d, a * f - c * c, b * c - a * e, a * d - b * b])
    det = a * adj[0] + b * adj[1] + c * adj[2]
    tiny = torch.finfo(ata.dtype).eps * 1e3 * ((a + d + f) / 3) ** 3
    return adj, torch.where(det.abs() > tiny, det, torch.full_like(det, torch.nan))


def _apply(adj: Tensor, det: Tensor, g: Tensor) -> Tensor:
    """(3, B) S^-1 g from the adjugate (6, B), determinant (B,) and right-hand sides (3, B)."""
    c00, c01, c02, c11, c12, c22 = adj
    inv_det = 1.0 / det
    return torch.stack([c00 * g[0] + c01 * g[1] + c02 * g[2], c01 * g[0] + c11 * g[1] + c12 * g[2],
                        c02 * g[0] + c12 * g[1] + c22 * g[2]]) * inv_det


def reprojection_errors(points: Tensor, pixels: Tensor, visible: Tensor, proj: Tensor) -> tuple[Tensor, Tensor]:
    """Reprojection error and depth of every observation.

    Args:
        points: (M, 3); pixels: (M, N, 2); visible: (M, N); proj: (N, 3, 4).
    Returns:
        error (M, N) pixels and depth (M, N) (z in each camera, K[2, 2] = 1); 0 where not visible.
    """
    Xh = torch.cat([points, torch.ones_like(points[:, :1])], dim=1)
    p = torch.einsum("nij,mj->mni", proj.to(points.dtype), Xh)  # (M, N, 3)
    z = p[..., 2]
    uv = p[..., :2] / torch.where(z.abs() < 1e-12, torch.full_like(z, 1e-12), z)[..., None]
    err = (uv - pixels).norm(dim=-1)
    return torch.where(visible, err, torch.zeros_like(err)), torch.where(visible, z, torch.zeros_like(z))


def max_triangulation_angle(points: Tensor, visible: Tensor, centres: Tensor) -> Tensor:
    """(M,) degrees: the largest angle at the point between the rays of any two observing views.

    Args:
        points: (M, 3); visible: (M, N); centres: (N, 3) camera centres.
    """
    rays = points[:, None, :] - centres[None].to(points.dtype)
    rays = rays / rays.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    cos = rays @ rays.transpose(1, 2)  # (M, N, N)
    pair = visible[:, :, None] & visible[:, None, :]
    cos = torch.where(pair, cos, torch.ones_like(cos))
    return torch.rad2deg(torch.arccos(cos.amin((1, 2)).clamp(-1.0, 1.0)))


def has_triangulation_angle(points: Tensor, visible: Tensor, centres: Tensor, anchor_view: Tensor,
                            min_deg: float) -> Tensor:
    """(M,) bool: ``max_triangulation_angle(...) >= min_deg``, mostly in O(N) instead of O(N²).

    On the sphere of ray directions, any pair's angle is at most twice the largest angle to the
    anchor's ray. So a ray at least ``min_deg`` from the anchor's decides "yes", all rays within
    ``min_deg / 2`` of it decide "no", and only the points in between get the pairwise test.

    Args:
        points: (M, 3); visible: (M, N) (the anchor view visible); centres: (N, 3); anchor_view: (M,).
    """
    rays = points[:, None, :] - centres[None].to(points.dtype)
    rays = rays / rays.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    anchor = rays[torch.arange(len(points), device=points.device), anchor_view]
    cos = torch.where(visible, (rays * anchor[:, None, :]).sum(-1), torch.ones_like(rays[..., 0])).amin(1)
    keep = cos <= math.cos(math.radians(min_deg))
    unsure = torch.nonzero(~keep & (cos <= math.cos(math.radians(min_deg / 2))))[:, 0]
    if len(unsure):
        keep[unsure] = max_triangulation_angle(points[unsure], visible[unsure], centres) >= min_deg
    return keep


def fundamental_matrices(cameras: Cameras) -> Tensor:
    """(N, N, 3, 3) F[i, k] with x_kᵀ F[i, k] x_i = 0; zero for two cameras with the same centre."""
    from ggpt.geometry.camera import relative_pose

    rel = relative_pose(cameras.extrinsics.double())  # rel[i, k]: camera i -> camera k
    R, t = rel[..., :3, :3], rel[..., :3, 3]
    tx = torch.zeros_like(R)
    tx[..., 0, 1], tx[..., 0, 2] = -t[..., 2], t[..., 1]
    tx[..., 1, 0], tx[..., 1, 2] = t[..., 2], -t[..., 0]
    tx[..., 2, 0], tx[..., 2, 1] = -t[..., 1], t[..., 0]
    Kinv = torch.linalg.inv(cameras.intrinsics.double())
    return Kinv.transpose(1, 2)[None] @ tx @ R @ Kinv[:, None]


def epipolar_errors(pixels: Tensor, visible: Tensor, anchor_view: Tensor, F: Tensor) -> Tensor:
    """(M, N) pixel distance of each observation to the epipolar line of its track's anchor.

    Args:
        pixels: (M, N, 2); visible: (M, N); anchor_view: (M,) long; F: (N, N, 3, 3).
    Returns:
        distances, 0 at the anchor, where not visible and where the line is undefined (F = 0).
    """
    xh = torch.cat([pixels, torch.ones_like(pixels[..., :1])], dim=-1).to(F.dtype)  # (M, N, 3)
    rows = torch.arange(len(anchor_view), device=pixels.device)
    xa = xh[rows, anchor_view]  # (M, 3)
    lines = torch.empty_like(xh)
    for i in range(F.shape[0]):  # a loop over anchor views (few); one GEMM each
        sel = torch.nonzero(anchor_view == i)[:, 0]
        if len(sel):
            lines[sel] = (xa[sel] @ F[i].permute(2, 0, 1).reshape(3, -1)).reshape(-1, F.shape[1], 3)
    num = (lines * xh).sum(-1).abs()
    den = lines[..., :2].norm(dim=-1)
    d = torch.where(den > 1e-12, num / den.clamp_min(1e-12), torch.zeros_like(num))
    return torch.where(visible, d, torch.zeros_like(d)).to(pixels.dtype)


def filter_points(points: Tensor, pixels: Tensor, visible: Tensor, anchor_view: Tensor, cameras: Cameras,
                  config: DLTConfig = DLTConfig(), F: Tensor | None = None) -> Tensor:
    """Which triangulated points to keep.

    A point is kept when it is finite, in front of every observing camera, reprojects within
    ``max_reproj_px`` in every observing view, has a largest pairwise triangulation angle of at
    least ``min_angle_deg``, and every observation lies within ``max_epipolar_px`` of the
    epipolar line of the track's anchor pixel.

    Args:
        points: (M, 3); pixels: (M, N, 2); visible: (M, N); anchor_view: (M,) long.
        F: (N, N, 3, 3) fundamental matrices of ``cameras`` (computed when not given).
    Returns:
        (M,) bool.
    """
    F = fundamental_matrices(cameras) if F is None else F
    proj, centres = cameras.proj, cameras.centers
    keep = torch.zeros(len(points), dtype=torch.bool, device=points.device)
    chunk = max(1, min(config.chunk_size, (1 << 26) // visible.shape[1] ** 2))  # the angle test is (B, N, N)
    for a in range(0, len(points), chunk):
        b = min(a + chunk, len(points))
        X, pix, vis = points[a:b], pixels[a:b], visible[a:b]
        finite = torch.isfinite(X).all(1)
        X = torch.where(finite[:, None], X, torch.zeros_like(X))
        err, z = reprojection_errors(X, pix, vis, proj)
        in_front = ((z > 0) | ~vis).all(1)
        reproj = err.amax(1) <= config.max_reproj_px
        angle = has_triangulation_angle(X, vis, centres, anchor_view[a:b], config.min_angle_deg)
        epi = epipolar_errors(pix, vis, anchor_view[a:b], F).amax(1) <= config.max_epipolar_px
        keep[a:b] = finite & in_front & reproj & angle & epi
    return keep
