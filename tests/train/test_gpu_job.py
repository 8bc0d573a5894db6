"""The GPU machine's job in miniature: ``tools/device/train.sh`` itself, on CPU, on the tiny windows."""

import io
import json
import os
import shutil
import subprocess
import sys
import tarfile
import time
from pathlib import Path

import pytest
import torch

from ggpt.train.gpu_job import OUT_FILES, check_outputs, publish

ROOT = Path(__file__).resolve().parents[2]
BUDGET_S = 30


@pytest.fixture(scope="module")
def miniature(train_data, tmp_path_factory):
    """One run of train.sh: 2 windows, window 000000 as the dev scene, a tiny package archive to unpack."""
    from ggpt.train.windows import cached_xs_path

    tmp = tmp_path_factory.mktemp("gpu_job")
    cache = tmp / "xs"
    dev = train_data / "000000"
    path = cached_xs_path(dev, "vggt", cache)
    path.parent.mkdir(parents=True)
    shutil.copyfile(dev / "xs_vggt.pt", path)
    archive = tmp / "site.tar.xz"
    with tarfile.open(archive, "w:xz") as tar:
        probe = b"SENT = True\n"
        info = tarfile.TarInfo("w32probe/__init__.py")
        info.size = len(probe)
        tar.addfile(info, io.BytesIO(probe))
    out = tmp / "OUT"
    env = {**os.environ, "OUT": str(out), "PYTHON": sys.executable, "GGPT_SITE_ARCHIVE": str(archive),
           "GGPT_SITE": str(tmp / "site"), "OMP_NUM_THREADS": "1"}
    cmd = ["bash", str(ROOT / "tools" / "device" / "train.sh"), "--data", str(train_data), "--dev", str(dev),
           "--xs-cache", str(cache), "--work", str(tmp / "work"), "--device", "cpu", "--amp", "none",
           "--chunks", "1", "--prefetch", "1", "--threads", "1", "--warmup", "20", "--eval-every", "1000",
           "--ckpt-minutes", "0.1", "--budget-s", str(BUDGET_S), "--export-reserve-s", "4"]
    t = time.time()
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=3 * BUDGET_S)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return out, time.time() - t, tmp, proc.stdout


def test_the_job_ends_within_its_budget_with_every_file_that_comes_back(miniature):
    out, took, tmp, stdout = miniature
    assert took < BUDGET_S + 20  # the interpreter's start is inside the budget too (slack for a loaded machine)
    assert sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file()) == sorted(OUT_FILES)
    assert check_outputs(out) == []
    assert (tmp / "site" / "w32probe" / "__init__.py").is_file() and "unpacked" in stdout


def test_the_report_counts_steps_points_and_dev_auc(miniature):
    out = miniature[0]
    report = json.loads((out / "report.json").read_text())
    assert report["steps"] >= 1 and report["steps"] == len(report["rows"])  # a loaded machine fits one step
    assert report["points_per_s"] > 0 and report["windows_in_use"] == 2 and 0 <= report["draw_wait_share"] <= 1
    curve = report["dev_curve"]  # the start, and the last weights evaluated before the deadline
    # the last weights are scored when the budget leaves time (a loaded machine may not)
    assert [c["step"] for c in curve] in ([0], [0, report["steps"]]) and curve[-1]["step"] == report["dev_auc5_last_step"]
    assert 0 <= report["dev_auc5_start"] <= 100 and report["dev_auc5_last"] == curve[-1]["auc5_ggpt"]
    card = json.loads((out / "last" / "card.json").read_text())
    assert card["steps"] == report["steps"] and card["best_refiner"] == "baseline"


def test_the_weights_are_float16_moved_from_the_shipped_ones(miniature):
    from safetensors.torch import load_file

    from ggpt.weights import shipped_checkpoint

    out = miniature[0]
    got = load_file(str(out / "last" / "model.safetensors"))
    start = load_file(str(shipped_checkpoint() / "model.safetensors"))
    assert {v.dtype for v in got.values() if v.is_floating_point()} == {torch.float16}
    assert any(not torch.equal(got[k], start[k]) for k in start if start[k].is_floating_point())


def test_reconstruct_refines_with_the_returned_weights(miniature):
    import ggpt
    from ggpt.commands.demo import sample_dir

    out, _, tmp, _ = miniature
    r = ggpt.reconstruct(sample_dir(), tmp / "rec", prior="file", width=64, progress=False, report=False,
                         refine="ggpt", checkpoint=str(out / "last"))
    assert r.paths["refined"].is_file() and torch.isfinite(r.reconstruction.points).all()
    assert r.metrics is not None and r.metrics["refined"]["auc5"] >= 0


def test_a_window_is_published_whole_with_the_mtime_its_prepared_file_checks(tmp_path):
    root = tmp_path / "staging" / "000003"
    root.mkdir(parents=True)
    for name in ("xs_pi3.pt", "prep_pi3.pt", "prior.npz"):
        (root / name).write_bytes(b"x")
    os.utime(root / "xs_pi3.pt", (1e9, 1e9))
    publish(root, tmp_path / "windows" / "000003", "pi3")
    got = tmp_path / "windows" / "000003"
    assert sorted(p.name for p in got.iterdir()) == ["prep_pi3.pt", "xs_pi3.pt"] and not root.exists()
    assert (got / "xs_pi3.pt").stat().st_mtime == 1e9 and not (tmp_path / "windows" / "000003.part").exists()


def test_check_outputs_names_what_would_not_come_back(tmp_path):
    for i in range(9):
        (tmp_path / f"f{i}").write_bytes(b"")
    (tmp_path / "a" / "b" / "c").mkdir(parents=True)
    (tmp_path / "a" / "b" / "c" / "deep").write_bytes(b"")
    with open(tmp_path / "big", "wb") as f:
        f.truncate(16 * 2**20 + 1)
    bad = check_outputs(tmp_path)
    assert "11 files (at most 8)" in bad and any("big is 16.0 MiB" in b for b in bad)
    assert any("deep is too deep" in b for b in bad)
