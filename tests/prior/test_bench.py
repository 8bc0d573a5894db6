"""``python -m ggpt.prior.bench``: the backend sees the images only; the scene's own prior is scored beside."""

from __future__ import annotations

from importlib.resources import files

from ggpt.io.scene import read_scene, resize_scene, write_scene
from ggpt.prior.bench import bench_scene, main
from ggpt.types import Scene


def _tiny_scene(tmp_path):
    sc = read_scene(str(files("ggpt") / "data" / "sample"))
    idx = [0, 1, 2]
    small = resize_scene(Scene(sc.views.subset(idx), sc.gt.subset(idx), sc.prior.subset(idx), sc.root), 130)
    write_scene(small, tmp_path / "scene")
    return tmp_path / "scene"


def test_backend_cannot_read_ground_truth(tmp_path):
    # the simulated backend needs ground truth: hidden from it, it fails, and the row says so
    row = bench_scene(_tiny_scene(tmp_path), backend="simulated")
    assert "needs ground truth" in row["error"]


def test_main_prints_a_table(tmp_path, capsys):
    assert main([str(_tiny_scene(tmp_path)), "--backend", "simulated", "--json", str(tmp_path / "out.json")]) == 0
    out = capsys.readouterr().out
    assert "| scene" in out and "needs ground truth" in out and (tmp_path / "out.json").exists()
