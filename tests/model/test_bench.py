"""``ggpt bench network``: its input, one real worker run, and the summary arithmetic."""

import json
from pathlib import Path

import pytest

from ggpt.model.bench import run_worker, sheet_input, summarize


def test_sheet_input_is_one_valid_chunk():
    inp = sheet_input(500)
    assert inp["coords"].shape == (500, 3) and int(inp["offsets"]) == 500
    assert int(inp["is_guidance"].sum()) == 100 and not (inp["has_link"] & inp["is_guidance"]).any()
    assert inp["coords"].min() >= 0 and inp["coords"].max() <= 1
    assert bool(inp["valid"].any())


def test_worker_measures_a_training_step_in_a_fresh_process(tmp_path):
    import torch

    torch.save(sheet_input(300), tmp_path / "in.pt")
    src = str(Path(__file__).resolve().parents[2] / "src")
    spec = {"src": src, "threads": 1, "config": "tiny", "mode": "train", "input": str(tmp_path / "in.pt"),
            "repeats": 1}
    res = run_worker(spec, tmp_path)
    assert res["threads"] == 1 and len(res["times_s"]) == 1 and res["times_s"][0] > 0
    assert res["peak_growth_bytes"] >= 0 and res["rss_before_bytes"] > 100e6  # torch is loaded
    json.dumps(res)


def _run(impl, threads, ms, kb, rnd=0):
    return {"impl": impl, "config": "tiny", "threads": threads, "round": rnd, "points": 100, "ms_per_point": ms,
            "cpu_ms_per_point": ms, "kb_per_point": kb, "load_before": 1.0, "load_after": 1.0}


def test_summary_takes_medians_and_old_over_new_ratios():
    rows = [_run("old", 1, 0.4, 60.0), _run("old", 1, 0.6, 64.0, 1), _run("old", 1, 0.5, 62.0, 2),
            _run("new", 1, 0.1, 10.0), _run("new", 1, 0.3, 12.0, 1), _run("new", 1, 0.2, 14.0, 2),
            _run("new", 2, 0.1, 11.0), {**_run("new", 1, None, 8.0), "round": None}]
    by = {(s["impl"], s["threads"]): s for s in summarize(rows)}
    new = by[("new", 1)]
    assert new["runs"] == 3 and new["ms_per_point"] == pytest.approx(0.2) and new["kb_per_point"] == 12.0
    assert new["kb_per_point_live"] == 8.0
    assert new["speedup_vs_old"] == pytest.approx(2.5) and new["memory_ratio_vs_old"] == pytest.approx(62 / 12)
    assert "speedup_vs_old" not in by[("new", 2)] and "speedup_vs_old" not in by[("old", 1)]
