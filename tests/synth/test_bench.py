"""Benchmark bookkeeping: splits, aggregation, markdown table, training shards."""

import json
from pathlib import Path

import pytest

from ggpt.synth.bench import (Job, benchmark_jobs, calibration, calibration_stem, calibration_table, job_seed,
                              split_families, train_jobs)
from ggpt.synth.generate import hash_seed


def test_benchmark_layout(tmp_path):
    jobs = benchmark_jobs(tmp_path, 2, None, ("indoor", "object"), (4, 8))
    assert len(jobs) == 8
    assert {Path(j.out).parent.name for j in jobs} == {"indoor-4", "indoor-8", "object-4", "object-8"}


SEED_SPLITS = {  # name: (split, families, sequence count)
    "bench": ("bench", None, 3 * 3 * 32),
    "dev": ("dev", None, 3 * 3 * 32),
    "ring": ("ring", None, 3 * 32),
    "realistic": ("realistic", None, 3 * 32),
    "dev-new": ("dev", ("ring", "realistic"), 2 * 3 * 32),
}


def test_every_split_draws_other_worlds_than_the_others(tmp_path):
    seeds = {}
    for name, (split, families, count) in SEED_SPLITS.items():
        seeds[name] = {job_seed(j) for j in benchmark_jobs(tmp_path, 32, None, families, split=split)}
        assert len(seeds[name]) == count, name
    names = list(seeds)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            assert not seeds[a] & seeds[b], (a, b)
    train = {hash_seed("train", i) for i in range(10000)}
    assert not set().union(*seeds.values()) & train
    with pytest.raises(ValueError, match="dev"):
        benchmark_jobs(tmp_path, 1, None, split="test")


def test_ring_and_realistic_splits(tmp_path):
    for split in ("ring", "realistic"):
        jobs = benchmark_jobs(tmp_path, 2, tmp_path / "no-such-hololens", split=split)
        assert {Path(j.out).parent.name for j in jobs} == {f"{split}-{n}" for n in (4, 8, 16)}
        assert {j.family for j in jobs} == {split} and {j.split for j in jobs} == {"bench"}
        assert len(jobs) == 6  # no hololens windows
        with pytest.raises(ValueError, match=split):
            benchmark_jobs(tmp_path, 2, None, ("indoor",), split=split)
    dev = benchmark_jobs(tmp_path, 1, None, ("ring", "realistic"), (8,), split="dev")
    assert [(j.family, j.split, Path(j.out).parent.name) for j in dev] == [("ring", "dev", "ring-8"),
                                                                          ("realistic", "dev", "realistic-8")]
    assert [Job("realistic", 8, i, "x").world for i in range(4)] == ["indoor", "object", "indoor", "object"]
    assert Job("ring", 8, 3, "x").world == "ring" and Job("object", 8, 3, "x").world == "object"
    assert split_families("dev") == split_families("bench") == ("indoor", "outdoor", "object")


def test_calibration_file_per_new_family():
    assert calibration_stem(("indoor", "outdoor", "object")) == calibration_stem(("indoor",)) == "calibration"
    assert calibration_stem(("ring",)) == "calibration_ring"
    assert calibration_stem(("ring", "realistic")) == "calibration_ring_realistic"


def test_cli_ring_split_writes_its_own_calibration(tmp_path, monkeypatch):
    import ggpt.synth.bench as bench
    from ggpt.cli import build_parser

    seen = []

    def fake_run_jobs(jobs, workers, desc):
        seen.extend(jobs)
        return [(j, {"vggt": {"auc5": 1.0, "auc10": 2.0, "pose_auc5": 3.0}}) for j in jobs]

    monkeypatch.setattr(bench, "run_jobs", fake_run_jobs)
    args = build_parser().parse_args(["synth", "benchmark", "--split", "ring", "--out", str(tmp_path),
                                      "--sequences", "2", "--views", "4", "8", "--workers", "1"])
    assert args.split == "ring" and args.sequences == 2 and args.views == [4, 8]
    assert args.func(args) == 0
    assert sorted(Path(j.out).parent.name for j in seen) == ["ring-4"] * 2 + ["ring-8"] * 2
    cal = json.loads((tmp_path / "calibration_ring.json").read_text())
    assert set(cal["splits"]) == {"ring-4", "ring-8"}
    assert "| ring-8 | 1.0 / 2.0 / 3.0 |" in (tmp_path / "calibration_ring.md").read_text()
    assert not (tmp_path / "calibration.json").exists()


def test_calibration_means_and_table():
    m = lambda a: {"vggt": {"auc5": a, "auc10": 2 * a, "pose_auc5": None}}
    res = [(Job("indoor", 8, 0, "x"), m(10.0)), (Job("indoor", 8, 1, "y"), m(20.0)), (Job("outdoor", 4, 0, "z"), m(1.0))]
    cal = calibration(res)
    assert list(cal) == ["indoor-8", "outdoor-4"]
    assert cal["indoor-8"]["vggt"] == {"auc5": 15.0, "auc10": 30.0, "pose_auc5": None, "sequences": 2}
    table = calibration_table(cal)
    assert "| indoor-8 | 15.0 / 30.0 / - |" in table


def test_train_shards_partition(tmp_path):
    shards = [train_jobs(tmp_path, 10, k, 3) for k in range(3)]
    idx = sorted(i for s in shards for i, _ in s)
    assert idx == list(range(10))


def test_a_sequence_scored_with_an_older_alignment_is_scored_again_from_its_files(tmp_path, monkeypatch):
    import json

    import torch

    from ggpt.geometry.camera import depth_to_world
    from ggpt.prior.simulated import PROFILES
    from ggpt.synth import bench
    from ggpt.synth.generate import Sequence
    from ggpt.types import Cameras, GroundTruth, Prior, Scene, Views

    n, h, w = 3, 24, 32
    K = torch.tensor([[30.0, 0, 15.5], [0, 30.0, 11.5], [0, 0, 1]]).expand(n, 3, 3).clone()
    E = torch.eye(4).repeat(n, 1, 1)
    E[:, 0, 3] = -0.1 * torch.arange(n, dtype=torch.float32)
    cams = Cameras(E, K, w, h)
    depth = 1.0 + 0.1 * torch.rand(n, h, w)
    gt = GroundTruth(depth, cams)
    priors = {p: Prior(depth_to_world(depth * (1.0 + 0.02 * i), E, K), torch.ones(n, h, w), cams)
              for i, p in enumerate(PROFILES)}
    views = Views(torch.rand(n, h, w, 3), [f"{j:06d}" for j in range(n)], [(w, h)] * n)
    seq = Sequence(Scene(views, gt, priors["vggt"]), priors, "indoor", 7)
    monkeypatch.setattr(bench, "render_sequence", lambda *a, **k: seq)
    job = bench.Job("indoor", n, 0, str(tmp_path / "indoor-3" / "0000"))
    _, first = bench.run_job(job)
    marker = tmp_path / "indoor-3" / "0000" / "done.json"
    info = json.loads(marker.read_text())
    assert info["scores_version"] == bench.SCORES_VERSION and set(first) == set(PROFILES)

    def no_render(*a, **k):
        raise AssertionError("a finished sequence is not rendered again")

    monkeypatch.setattr(bench, "render_sequence", no_render)
    assert bench.run_job(job)[1] == first  # up to date: the stored scores
    stale = {**info, "scores": {p: {"auc5": -1.0} for p in PROFILES}, "scores_version": 1}
    marker.write_text(json.dumps(stale))
    _, again = bench.run_job(job)
    assert again == first and json.loads(marker.read_text())["scores_version"] == bench.SCORES_VERSION
