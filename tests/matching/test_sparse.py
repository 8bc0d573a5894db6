import numpy as np
import torch

from ggpt.geometry.camera import depth_to_world, project
from ggpt.geometry.rotation import axis_angle_to_matrix
from ggpt.matching.sparse import SparseConfig, correct_warp, mutual_ratio_matches


def _slow_mutual_ratio(da, db, ratio):
    """Every descriptor of a by brute force: nearest and second nearest in b, and back."""
    out = []
    for i, d in enumerate(da):
        dist = np.linalg.norm(db - d, axis=1)
        order = np.argsort(dist)
        j = order[0]
        if not dist[order[0]] < ratio * dist[order[1]]:
            continue
        back = np.linalg.norm(da - db[j], axis=1)
        border = np.argsort(back)
        if border[0] == i and back[border[0]] < ratio * back[border[1]]:
            out.append((i, j))
    return np.array(out, np.int64).reshape(-1, 2)


def test_mutual_ratio_matches_agree_with_brute_force():
    rng = np.random.default_rng(0)
    db = rng.normal(size=(300, 16)).astype(np.float32)
    da = np.concatenate([db[:150] + 0.05 * rng.normal(size=(150, 16)), rng.normal(size=(100, 16))]).astype(np.float32)
    fast = mutual_ratio_matches(da, db, 0.8)
    slow = _slow_mutual_ratio(da, db, 0.8)
    assert len(slow) > 100
    assert sorted(map(tuple, fast.tolist())) == sorted(map(tuple, slow.tolist()))


def test_correct_warp_removes_a_large_camera_error_from_sparse_matches():
    """A wall with a bump, seen at a narrow field of view; the prior's camera k is 2 degrees off (~60 px)."""
    h, w, f = 96, 128, 1000.0
    K = torch.tensor([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1.0]])
    ys, xs = torch.meshgrid(torch.arange(h, dtype=torch.float32), torch.arange(w, dtype=torch.float32), indexing="ij")
    depth = 5.0 + 0.3 * torch.exp(-((xs - 60) ** 2 + (ys - 40) ** 2) / 400)
    E_i = torch.eye(4)
    points = depth_to_world(depth[None], E_i[None], K[None])[0]  # (H, W, 3), the prior's (here exact) points
    E_k = torch.eye(4)
    E_k[:3, :3] = axis_angle_to_matrix(torch.tensor([0.0, 0.03, 0.0]))
    E_k[:3, 3] = torch.tensor([-0.3, 0.0, 0.0])
    E_prior = E_k.clone()
    E_prior[:3, :3] = axis_angle_to_matrix(torch.tensor([0.02, 0.02, 0.0])) @ E_k[:3, :3]
    truth, _ = project(points.reshape(-1, 3), E_k, K)
    truth = truth.reshape(h, w, 2)
    prior_warp, _ = project(points.reshape(-1, 3), E_prior, K)
    prior_warp = prior_warp.reshape(h, w, 2)
    # 200 sparse matches with 0.3 px noise, 20 % of them wrong
    rng = np.random.default_rng(1)
    pix_i = np.stack([rng.uniform(5, w - 6, 200), rng.uniform(5, h - 6, 200)], 1).astype(np.float32)
    pix_k = truth[pix_i[:, 1].round().astype(int), pix_i[:, 0].round().astype(int)].numpy()
    pix_i = pix_i.round()
    pix_k = pix_k + rng.normal(0, 0.3, pix_k.shape).astype(np.float32)
    pix_k[:40] += rng.uniform(-30, 30, (40, 2)).astype(np.float32)
    c = correct_warp(points, E_prior, K, prior_warp, pix_i, pix_k, SparseConfig())
    before = (prior_warp - truth).norm(dim=-1)
    after = (c.warp - truth).norm(dim=-1)
    assert c.method == "pnp+field" and before.median() > 20
    assert after.median() < 0.5 and c.median_shift_px > 20
    # too few matches: the prior's warp is kept as it is
    few = correct_warp(points, E_prior, K, prior_warp, pix_i[:10], pix_k[:10])
    assert few.method == "prior" and few.warp is prior_warp


def test_consistent_matches_survives_a_ransac_that_asserts(monkeypatch):
    """OpenCV's MAGSAC raises (``!model.empty()``) on some degenerate pairs (dev ring-8 scene 2);
    the pair must then count as unmatched, not end the run."""
    import cv2

    from ggpt.matching import sparse

    rng = np.random.default_rng(0)
    desc = rng.normal(size=(40, 128)).astype(np.float32)
    feats = sparse.Features(rng.uniform(0, 500, (40, 2)).astype(np.float32), desc)
    pa, pb = sparse.consistent_matches(feats, feats)
    assert len(pa) == len(pb) >= 8  # identical views: every match is consistent

    def raising(*args, **kwargs):
        raise cv2.error("OpenCV(5.1.0) estimator.cpp:418: error: (-215:Assertion failed) !model.empty()")

    monkeypatch.setattr(sparse.cv2, "findFundamentalMat", raising)
    pa, pb = sparse.consistent_matches(feats, feats)
    assert pa.shape == pb.shape == (0, 2)
