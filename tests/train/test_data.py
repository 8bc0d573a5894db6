import pytest
import torch

from ggpt.refine.ggpt_refiner import (
    PreparedScene,
    collate,
    sample_training_chunk,
)
from ggpt.refine.patches import PatchConfig
from ggpt.train.data import (
    GRID_STRIDE,
    SamplingConfig,
    WindowSet,
    prepare_window,
    window_items,
)


def test_window_items_and_prepared_cache(train_data):
    assert window_items(train_data) == [(train_data / "000000", "vggt"), (train_data / "000001", "vggt")]
    assert (train_data / "000000" / "prep_vggt.pt").is_file()
    prep = prepare_window(train_data / "000000", "vggt")  # read back from the cache
    assert isinstance(prep, PreparedScene) and set(prep.dense) == {"prior", "baseline"}
    n, h, w, _ = prep.gt.shape
    assert (n, h, w) == (2, -(-388 // GRID_STRIDE), -(-518 // GRID_STRIDE))
    # the GT lands on the (noisy, few-outlier) X_s links: median gap of a few millimetres
    both = prep.valid & prep.has_link
    gap = (prep.gt[both] - prep.link[both]).norm(dim=-1)
    assert float(gap.median()) < 0.015


def test_empty_data_folder_names_the_command(tmp_path):
    with pytest.raises(FileNotFoundError, match="synth train"):
        window_items(tmp_path)


def _slow_chunk(prep: PreparedScene, mode: str, center: torch.Tensor, r: float, py: int, px: int, k: int):
    """Brute force: every point of phase (py, px) of the stride-k grid, one at a time, inside the cube."""
    dense = prep.dense[mode]
    n, h, w, _ = dense.shape
    rows = []
    for i in range(n):
        for y in range(py, h, k):
            for x in range(px, w, k):
                if bool(((dense[i, y, x] - center).abs() <= r).all()):
                    rows.append((dense[i, y, x], prep.gt[i, y, x], bool(prep.valid[i, y, x])))
    return rows


def test_sampled_chunk_is_the_phase_grid_inside_the_cube(train_data):
    prep = prepare_window(train_data / "000001", "vggt")
    cfg = PatchConfig(half_width_frac=0.05, min_guidance=10)  # a small cube: few points for the slow twin
    b = sample_training_chunk(prep, "prior", torch.Generator().manual_seed(3), cfg, dense_stride=6, max_guidance=None)
    assert b is not None and b.offsets.tolist() == [b.num_points]
    assert torch.allclose(b.scale, torch.ones_like(b.scale))  # the cube did not shrink
    r, c = float(b.half_width[0]), b.center[0]
    py, px = (int(v) // GRID_STRIDE for v in b.phase[0])
    slow = _slow_chunk(prep, "prior", c, r, py, px, 6 // GRID_STRIDE)
    dense = ~b.is_guidance
    assert int(dense.sum()) == len(slow) > 0
    lower = c - r
    assert torch.allclose(b.coords[dense], torch.stack([(p - lower) / (2 * r) for p, _, _ in slow]), atol=1e-5)
    v = torch.tensor([ok for _, _, ok in slow])
    assert torch.equal(b.valid[dense], v) and not b.valid[b.is_guidance].any()
    tgt = torch.stack([(t - lower) / (2 * r) for _, t, _ in slow])
    assert torch.allclose(b.target[dense][v], tgt[v], atol=1e-5)
    # guidance: every X_s point in the cube (max_guidance=None keeps them all)
    inside = ((prep.guide - c).abs() <= r).all(dim=1)
    assert int(b.is_guidance.sum()) == int(inside.sum())


def test_collate_shifts_offsets(train_data):
    prep = prepare_window(train_data / "000000", "vggt")
    g = torch.Generator().manual_seed(0)
    cfg = PatchConfig(half_width_frac=0.08, min_guidance=10)
    a = sample_training_chunk(prep, "prior", g, cfg)
    b = sample_training_chunk(prep, "baseline", g, cfg)
    c = collate([a, b])
    assert c.offsets.tolist() == [a.num_points, a.num_points + b.num_points]
    assert torch.equal(c.coords, torch.cat([a.coords, b.coords]))


def test_sampler_rejects_unprepared_mode_and_bad_stride(train_data):
    prep = prepare_window(train_data / "000000", "vggt")
    g = torch.Generator().manual_seed(0)
    with pytest.raises(ValueError, match="no 'other' input"):
        sample_training_chunk(prep, "other", g)
    with pytest.raises(ValueError, match="multiple"):
        sample_training_chunk(prep, "prior", g, dense_stride=4)
    with pytest.raises(ValueError, match="multiple of 3"):
        SamplingConfig(dense_stride=4)


def test_window_set_draw_is_reproducible(train_data):
    ws = WindowSet(train_data, SamplingConfig(patches=PatchConfig(half_width_frac=0.08, min_guidance=10)))
    a = ws.sample(2, ("prior", "baseline"), torch.Generator().manual_seed(5))
    b = ws.sample(2, ("prior", "baseline"), torch.Generator().manual_seed(5))
    assert torch.equal(a.coords, b.coords) and torch.equal(a.target, b.target) and a.valid.any()
