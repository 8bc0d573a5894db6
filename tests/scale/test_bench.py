"""``ggpt bench scale`` on a tiny sequence (the embedded sample at width 64), and its summary and plot."""

import json
import math
from argparse import Namespace
from pathlib import Path

import numpy as np
import pytest

from ggpt.cli import main
from ggpt.scale.bench import (CENTRE_KEYS, MEM_KEYS, ROW_KEYS, SCORE_KEYS, TIME_KEYS, Sequence, cut_scene, empty_row,
                              fit_exponent, longest_sequences, run_one, summarize)
from ggpt.scale.plot import plot_scaling


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory) -> Path:
    """``indoor-6/0000``: the sample at width 64; ``indoor-3/0000`` a shorter one that must not be picked;
    ``outdoor-4/0000``: images and cameras but no prior (its runs fail)."""
    from ggpt.commands.demo import sample_dir
    from ggpt.io.scene import read_scene, resize_scene, write_scene
    from ggpt.types import Scene

    root = tmp_path_factory.mktemp("long")
    scene = resize_scene(read_scene(sample_dir()), 64)
    write_scene(scene, root / "indoor-6" / "0000")
    idx = [0, 1, 2]
    write_scene(Scene(scene.views.subset(idx), scene.gt.subset(idx), scene.prior.subset(idx)), root / "indoor-3" / "0000")
    idx = [0, 1, 2, 3]
    write_scene(Scene(scene.views.subset(idx), scene.gt.subset(idx), None), root / "outdoor-4" / "0000")
    return root


def test_longest_sequences_picks_the_largest_n(tiny_data):
    seqs = longest_sequences(tiny_data, ["indoor", "outdoor", "object"])
    assert set(seqs) == {"indoor", "outdoor"}
    assert seqs["indoor"].views == 6 and seqs["indoor"].root == tiny_data / "indoor-6" / "0000"


def test_cut_scene_keeps_the_first_views(tiny_data, tmp_path):
    from ggpt.io.scene import read_scene

    full = read_scene(tiny_data / "indoor-6" / "0000", target_width=64)
    cut = read_scene(cut_scene(tiny_data / "indoor-6" / "0000", 4, tmp_path / "cut"), target_width=64)
    assert len(cut) == 4 and cut.views.names == full.views.names[:4]
    assert np.array_equal(cut.prior.points.numpy(), full.prior.points[:4].numpy())
    assert np.array_equal(cut.gt.depths.numpy(), full.gt.depths[:4].numpy())
    assert np.array_equal(cut.gt.cameras.extrinsics.numpy(), full.gt.cameras.extrinsics[:4].numpy())
    with pytest.raises(ValueError, match="fewer than 7"):
        cut_scene(tiny_data / "indoor-6" / "0000", 7, tmp_path / "too-many")


def test_bench_scale_end_to_end(tiny_data, tmp_path, capsys):
    """Two view counts of the sample through the whole chain, a family whose runs fail, JSON and plot."""
    out, plot = tmp_path / "scale.json", tmp_path / "scaling.png"
    rc = main(["bench", "scale", "--data", str(tiny_data), "--json", str(out), "--views", "2", "3", "9",
               "--families", "indoor", "outdoor", "--width", "64", "--refine", "prior", "--plot", str(plot)])
    assert rc == 0
    data = json.loads(out.read_text())
    runs = data["runs"]
    assert [(r["family"], r["views"]) for r in runs] == [("indoor", 2), ("indoor", 3), ("outdoor", 2), ("outdoor", 3)]
    for r in runs:
        assert set(ROW_KEYS) <= set(r)
        assert r["all_pairs"] is False
    for r in runs[:2]:
        assert r["error"] is None
        assert 0 < r["pairs"] <= r["views"] * (r["views"] - 1)
        for k in TIME_KEYS + MEM_KEYS + SCORE_KEYS:
            assert isinstance(r[k], float) and math.isfinite(r[k]), k
        assert r["time_sfm_s"] >= r["time_matching_s"] > 0
        assert r["time_total_s"] == pytest.approx(r["time_prior_s"] + r["time_refine_s"] + r["time_outputs_s"]
                                                  + r["time_sfm_s"], rel=0.2)
        assert r["peak_mem_gb"] == max(r[f"peak_mem_{s}_gb"] for s in ("prior", "grounding", "refine", "outputs"))
        assert 0.05 < r["peak_mem_gb"] < 8
        assert isinstance(r["grounding_rounds"], int) and r["ba_decision"] in ("accepted", "rejected", "skipped", "failed")
    assert all(runs[0][k] is None for k in CENTRE_KEYS)  # two cameras: no similarity of their centres to judge
    assert all(isinstance(runs[1][k], float) and runs[1][k] >= 0 for k in CENTRE_KEYS)
    for r in runs[2:]:  # no prior.npz: the run fails, its numbers are n/a (None), never 0
        assert "no prior.npz" in r["error"]
        assert all(r[k] is None for k in TIME_KEYS + SCORE_KEYS + ("pairs", "peak_mem_grounding_gb"))
    summary = data["summary"]
    assert summary["indoor"]["time_exponent"] is None  # no run with 16 views or more
    assert set(summary["indoor"]["seconds_per_view"]) == {"2", "3"}
    assert summary["outdoor"]["failed_runs"] == 2 and summary["outdoor"]["max_peak_mem_gb"] is None
    assert plot.stat().st_size > 10_000
    printed = capsys.readouterr().out
    assert "| indoor | 2 |" in printed and "n/a" in printed


def test_a_run_past_its_timeout_is_recorded_as_failed(tiny_data):
    args = Namespace(width=64, partners=0, pair_rank=None, pair_degree=None, refine="prior", checkpoint=None,
                     threads=1, timeout=0.5)
    row = run_one(Sequence("indoor", tiny_data / "indoor-6" / "0000", 6), 2, False, args)
    assert row["error"].startswith("timeout") and row["time_total_s"] is None and row["views"] == 2


def test_fit_exponent_against_a_hand_made_power_law():
    views = [8, 16, 32, 50, 100]
    times = [3.0 * v ** 1.5 for v in views]
    assert fit_exponent(views, times) == pytest.approx(1.5)
    assert fit_exponent(views, [10.0 if v < 16 else 2.0 * v for v in views]) == pytest.approx(1.0)  # 8 views ignored
    assert fit_exponent([8, 16], [1.0, 2.0]) is None  # a single point from 16 views on
    assert fit_exponent([16, 32, 50], [1.0, None, 4.0]) == pytest.approx(math.log(4) / math.log(50 / 16))


def test_summary_and_plot_with_exhaustive_rows_and_gaps(tmp_path):
    rows = []
    for views in (8, 16, 32):
        for exhaustive in (False, True):
            r = empty_row("indoor", views, exhaustive, "baseline")
            t = 2.0 * views ** (2 if exhaustive else 1)
            r.update(time_prior_s=0.1 * views, time_matching_s=0.5 * t, time_sfm_s=0.8 * t, time_refine_s=0.1 * t,
                     time_outputs_s=0.05 * views, time_total_s=t, peak_mem_gb=0.1 * views,
                     peak_mem_prior_gb=0.05 * views, peak_mem_grounding_gb=0.1 * views)
            rows.append(r)
    rows.append({**empty_row("indoor", 50, False, "baseline"), "error": "MemoryError"})
    summary = summarize(rows)
    assert summary["indoor"]["time_exponent"] == pytest.approx(1.0)
    assert summary["indoor all pairs"]["time_exponent"] == pytest.approx(2.0)
    assert summary["indoor"]["failed_runs"] == 1 and summary["indoor all pairs"]["failed_runs"] == 0
    assert summary["indoor"]["seconds_per_view"] == {"8": 2.0, "16": 2.0, "32": 2.0}
    assert summary["indoor"]["max_peak_mem_gb"] == pytest.approx(3.2)
    path = plot_scaling(rows, tmp_path / "docs" / "scaling.png")
    assert path.is_file() and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
