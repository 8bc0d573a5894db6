import logging

import torch

from ggpt.geometry import apply_sim3, axis_angle_to_matrix, robust_sim3, umeyama
from ggpt.geometry.align import Sim3


def random_sim() -> tuple[float, torch.Tensor, torch.Tensor]:
    return 2.7, axis_angle_to_matrix(torch.tensor([0.3, -1.1, 0.7])), torch.tensor([1.0, -2.0, 0.5])


def test_umeyama_recovers_similarity():
    s, R, t = random_sim()
    x = torch.randn(200, 3)
    y = s * x @ R.T + t
    sim = umeyama(x, y)
    assert abs(sim.scale - s) < 1e-6 * s
    assert torch.allclose(sim.R, R, atol=1e-6)
    assert torch.allclose(sim.t, t, atol=1e-5)


def test_weighted_umeyama_ignores_zero_weight_outliers():
    s, R, t = random_sim()
    x = torch.randn(100, 3)
    y = s * x @ R.T + t
    y[:20] += 5.0
    w = torch.ones(100)
    w[:20] = 0
    sim = umeyama(x, y, w)
    assert abs(sim.scale - s) < 1e-5
    assert torch.allclose(sim.R, R, atol=1e-5)


def test_robust_sim3_with_30_percent_outliers():
    s, R, t = random_sim()
    x = torch.randn(1000, 3)
    y = s * x @ R.T + t
    y[:300] += torch.randn(300, 3)
    sim = robust_sim3(x, y)
    assert sim.robust
    assert abs(sim.scale - s) < 1e-4
    assert torch.allclose(sim.R, R, atol=1e-4)
    assert abs(sim.inlier_ratio - 0.7) < 0.02
    plain = umeyama(x, y)
    assert abs(plain.scale - s) > 10 * abs(sim.scale - s)


def test_robust_sim3_falls_back_with_warning(caplog, monkeypatch):
    import pycolmap

    monkeypatch.setattr(pycolmap, "estimate_sim3d_robust", lambda *a, **k: None)
    s, R, t = random_sim()
    x = torch.randn(50, 3)
    with caplog.at_level(logging.WARNING):
        sim = robust_sim3(x, s * x @ R.T + t)
    assert not sim.robust and "falling back to Umeyama" in caplog.text
    assert abs(sim.scale - s) < 1e-5


def test_transform_extrinsics_moves_cameras_with_points():
    from ggpt.geometry import project

    s, R, t = random_sim()
    sim = Sim3(s, R, t)
    E = torch.eye(4)[None].clone()
    E[0, :3, 3] = torch.tensor([0.1, 0.2, 3.0])
    K = torch.tensor([[[100.0, 0, 50], [0, 100, 50], [0, 0, 1]]])
    x = torch.randn(1, 20, 3)
    pix, z = project(x, E, K)
    pix2, z2 = project(apply_sim3(sim, x), sim.transform_extrinsics(E), K)
    assert torch.allclose(pix, pix2, atol=1e-3)
    assert torch.allclose(z2, z * s, atol=1e-4)


def test_restarts_keep_the_run_with_the_most_inliers(monkeypatch):
    """The slow twin: one pycolmap call per seed, and the largest inlier count wins (the first on ties)."""
    import pycolmap

    s, R, t = random_sim()
    x = torch.randn(400, 3)
    y = s * x @ R.T + t
    real = pycolmap.estimate_sim3d_robust
    seeds, counts = [], {0: 10, 1: 30, 2: 30, 3: 5}

    def fake(src, dst, opts):
        seeds.append(opts.random_seed)
        out = real(src, dst, opts)
        return {**out, "num_inliers": counts[opts.random_seed], "seed": opts.random_seed}

    monkeypatch.setattr(pycolmap, "estimate_sim3d_robust", fake)
    sim = robust_sim3(x, y, restarts=4)
    assert seeds == [0, 1, 2, 3] and sim.robust and abs(sim.scale - s) < 1e-4
    picked = []
    monkeypatch.setattr(pycolmap, "estimate_sim3d_robust",
                        lambda a, b, o: picked.append(o.random_seed) or (None if o.random_seed != 2 else real(a, b, o)))
    assert robust_sim3(x, y, restarts=4).robust and picked == [0, 1, 2, 3]  # runs that find nothing are skipped
    import pytest

    with pytest.raises(ValueError, match="restarts"):
        robust_sim3(x, y, restarts=0)


def test_restarts_find_the_similarity_when_three_quarters_are_outliers():
    s, R, t = random_sim()
    g = torch.Generator().manual_seed(5)
    x = torch.randn(4000, 3, generator=g)
    y = s * x @ R.T + t
    y[1000:] += 0.05 + 0.5 * torch.rand(3000, 3, generator=g)  # 75 % off by 5-55 cm, biased one way
    for seed in range(8):  # one run alone (restarts=1) found nothing with seeds 0, 6 and 7 (pycolmap 4.2)
        sim = robust_sim3(x, y, seed=seed)
        assert abs(sim.scale - s) < 1e-3 and torch.allclose(sim.t, t, atol=1e-2), seed
        assert abs(sim.inlier_ratio - 0.25) < 0.01
