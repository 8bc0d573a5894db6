"""Benchmark bookkeeping: splits, aggregation, markdown table, training shards."""

from pathlib import Path

import pytest

from ggpt.synth.bench import Job, benchmark_jobs, calibration, calibration_table, job_seed, train_jobs
from ggpt.synth.generate import hash_seed


def test_benchmark_layout(tmp_path):
    jobs = benchmark_jobs(tmp_path, 2, None, ("indoor", "object"), (4, 8))
    assert len(jobs) == 8
    assert {Path(j.out).parent.name for j in jobs} == {"indoor-4", "indoor-8", "object-4", "object-8"}


def test_dev_split_draws_other_worlds_than_the_evaluation_splits(tmp_path):
    seeds = {split: {job_seed(j) for j in benchmark_jobs(tmp_path, 32, None, split=split)} for split in ("bench", "dev")}
    assert len(seeds["bench"]) == len(seeds["dev"]) == 3 * 3 * 32
    assert not seeds["bench"] & seeds["dev"]
    assert not (seeds["bench"] | seeds["dev"]) & {hash_seed("train", i) for i in range(10000)}
    with pytest.raises(ValueError, match="dev"):
        benchmark_jobs(tmp_path, 1, None, split="test")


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
