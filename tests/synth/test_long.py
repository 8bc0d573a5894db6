"""The long split: a walk-through rendered once, its prefixes written as slices (images, cameras, priors)."""

import json
from functools import partial
from pathlib import Path

import numpy as np
import pytest
import torch

import ggpt.synth.bench as bench
import ggpt.synth.long as long_mod
from ggpt.io.scene import read_scene
from ggpt.synth.bench import SPLITS, benchmark_jobs, job_seed, merge_calibration, run_long_job
from ggpt.synth.generate import hash_seed, simulate_priors
from ggpt.synth.long import prefix, render_long
from ggpt.synth.walk import overlap_stats

TINY = {"width": 48, "height": 36}


@pytest.fixture(scope="module")
def outdoor_walk():  # 96 px wide: at 48 the probe's pixels are too coarse for overlap to fall off with distance
    return render_long("outdoor", 24, seed=3, profiles=("vggt", "pi3"), width=96, height=72)


def test_prefix_is_the_slice_of_the_full_sequence(outdoor_walk):
    seq = outdoor_walk.sequence
    part = prefix(seq, 7)
    assert len(part.scene) == 7 and part.scene.views.names == seq.scene.views.names[:7]
    assert torch.equal(part.scene.views.images, seq.scene.views.images[:7])
    assert torch.equal(part.scene.gt.depths, seq.scene.gt.depths[:7])
    assert torch.equal(part.scene.gt.cameras.extrinsics, seq.scene.gt.cameras.extrinsics[:7])
    assert torch.equal(part.scene.gt.cameras.intrinsics, seq.scene.gt.cameras.intrinsics[:7])
    assert set(part.priors) == {"vggt", "pi3"} and part.scene.prior is part.priors["vggt"]
    for name, p in part.priors.items():
        full = seq.priors[name]
        assert torch.equal(p.points, full.points[:7]) and torch.equal(p.conf, full.conf[:7])
        assert torch.equal(p.cameras.extrinsics, full.cameras.extrinsics[:7])
    # a prior simulated on the prefix alone would be another one (other seed, other similarity frame)
    again = simulate_priors(part.scene.gt, part.scene.views.images, seq.seed, ("vggt",))["vggt"]
    assert not torch.allclose(again.points, part.priors["vggt"].points)
    with pytest.raises(ValueError, match="25 views"):
        prefix(seq, 25)


def test_outdoor_walk_overlaps_neighbours_and_forgets_far_views(outdoor_walk):
    walk = outdoor_walk.walk
    st = overlap_stats(walk.overlap, far=12)
    assert st["consecutive_min"] >= 0.45 and 0.7 <= st["consecutive_median"] <= 0.85
    sym = (walk.overlap + walk.overlap.T) / 2
    by_gap = [np.mean(np.diag(sym, g)) for g in range(1, 24)]
    assert by_gap[0] > by_gap[3] > by_gap[7] and np.mean(by_gap[11:]) < 0.15  # 12 or more steps apart: little
    fov = 2 * np.rad2deg(np.arctan(48 / walk.cameras.intrinsics[:, 0, 0].numpy()))
    assert ((fov >= 55) & (fov <= 75)).all() and np.allclose(fov, fov[0])  # the outdoor family's field of view
    z = walk.cameras.centers[:, 2].numpy()
    assert ((z > 1.45) & (z < 1.85)).all()  # pedestrian height
    assert np.diff(walk.arc).min() >= 0.3 - 1e-9  # every view moves on


def test_long_job_writes_prefix_folders_that_read_back_as_slices(tmp_path, monkeypatch):
    monkeypatch.setattr(long_mod, "render_long", partial(render_long, profiles=("vggt",), **TINY))
    jobs = benchmark_jobs(tmp_path, 1, None, ("indoor",), (12, 5), split="long")
    assert [(j.num_views, j.prefixes, Path(j.out).relative_to(tmp_path).as_posix()) for j in jobs] == [
        (12, (5, 12), "indoor-12/0000")]
    res = run_long_job(jobs[0])
    assert [(j.num_views, Path(j.out).parent.name, j.prefixes) for j, _ in res] == [(5, "indoor-5", ()),
                                                                                  (12, "indoor-12", ())]
    full = read_scene(tmp_path / "indoor-12" / "0000", target_width=48)
    part = read_scene(tmp_path / "indoor-5" / "0000", target_width=48)
    assert len(full) == 12 and len(part) == 5
    assert torch.equal(part.views.images, full.views.images[:5])
    assert torch.equal(part.gt.depths, full.gt.depths[:5])
    assert torch.equal(part.gt.cameras.extrinsics, full.gt.cameras.extrinsics[:5])
    assert torch.equal(part.prior.points, full.prior.points[:5])
    cov = np.load(tmp_path / "indoor-12" / "0000" / "covisibility.npy")
    np.testing.assert_array_equal(np.load(tmp_path / "indoor-5" / "0000" / "covisibility.npy"), cov[:5, :5])
    info = json.loads((tmp_path / "indoor-5" / "0000" / "done.json").read_text())
    assert info["prefix_of"] == "indoor-12/0000" and info["views"] == 5 and info["world"] == "suite"
    expected = overlap_stats(cov[:5, :5].astype(np.float64))
    assert info["walk"]["consecutive_median"] == pytest.approx(expected["consecutive_median"], rel=1e-5)
    assert info["walk"]["far_pairs"] == 0 and info["walk"]["far_share_below"] is None
    assert (tmp_path / "walk_indoor_0000.png").stat().st_size > 10_000
    monkeypatch.setattr(long_mod, "render_long", lambda *a, **k: pytest.fail("a finished sequence was rendered again"))
    assert [s for _, s in run_long_job(jobs[0])] == [s for _, s in res]


def test_cli_long_split_defaults_and_calibration(tmp_path, monkeypatch):
    from ggpt.cli import build_parser

    seen = []

    def fake_run_jobs(jobs, workers, desc):
        seen.extend(jobs)
        return [(j.__class__(j.family, n, j.index, str(tmp_path / f"{j.family}-{n}" / "0000"), split=j.split),
                 {"vggt": {"auc5": float(n), "auc10": 2.0, "pose_auc5": 3.0}}) for j in jobs for n in j.prefixes]

    monkeypatch.setattr(bench, "run_jobs", fake_run_jobs)
    old = {"vggt": {"auc5": 1.0, "auc10": 2.0, "pose_auc5": 3.0, "sequences": 8}}
    (tmp_path / "calibration.json").write_text(json.dumps({"splits": {"object-8": old}}))
    args = build_parser().parse_args(["synth", "benchmark", "--split", "long", "--out", str(tmp_path), "--workers", "1"])
    assert args.func(args) == 0
    assert [(j.family, j.num_views, j.prefixes, j.split) for j in seen] == [("indoor", 100, (32, 50, 100), "long"),
                                                                           ("outdoor", 100, (32, 50, 100), "long")]
    cal = json.loads((tmp_path / "calibration.json").read_text())["splits"]
    assert list(cal) == ["indoor-32", "indoor-50", "indoor-100", "outdoor-32", "outdoor-50", "outdoor-100", "object-8"]
    assert cal["outdoor-50"]["vggt"]["auc5"] == 50.0 and cal["object-8"] == old
    assert "| indoor-100 | 100.0 / 2.0 / 3.0 |" in (tmp_path / "calibration.md").read_text()
    seen.clear()
    args = build_parser().parse_args(["synth", "benchmark", "--split", "long", "--out", str(tmp_path), "--views",
                                      "20", "8", "--sequences", "2"])
    args.func(args)
    assert [(j.num_views, j.prefixes, j.index) for j in seen] == [(20, (8, 20), 0), (20, (8, 20), 1)] * 2
    with pytest.raises(ValueError, match="long"):
        benchmark_jobs(tmp_path, 1, None, ("object",), split="long")
    assert "long" in SPLITS


def test_long_seeds_are_their_own_stream(tmp_path):
    long_seeds = {job_seed(j) for j in benchmark_jobs(tmp_path, 32, None, split="long")}
    assert len(long_seeds) == 64
    others = set()
    for split in ("bench", "dev", "ring", "realistic"):
        others |= {job_seed(j) for j in benchmark_jobs(tmp_path, 32, None, split=split)}
    others |= {job_seed(j) for j in benchmark_jobs(tmp_path, 32, None, ("ring", "realistic"), split="dev")}
    assert not long_seeds & others
    assert not long_seeds & {hash_seed("train", i) for i in range(10000)}
    dev = benchmark_jobs(tmp_path, 32, None, split="long-dev")  # walks to tune on: a stream of their own
    assert all(j.split == "long-dev" and j.prefixes for j in dev)
    dev_seeds = {job_seed(j) for j in dev}
    assert len(dev_seeds) == 64 and not dev_seeds & (long_seeds | others)


def test_merge_calibration_keeps_other_splits_in_order():
    old = {"indoor-8": {"a": 1}, "object-8": {"a": 2}, "indoor-16": {"a": 3}}
    new = {"indoor-16": {"a": 4}, "outdoor-16": {"a": 5}}
    out = merge_calibration(old, new)
    assert list(out) == ["indoor-8", "indoor-16", "outdoor-16", "object-8"]
    assert out["indoor-16"] == {"a": 4}
