import torch

from ggpt.geometry.camera import pixel_grid
from ggpt.matching.bench import gt_warp, match_scores
from ggpt.matching.cycle import cycle_error
from ggpt.types import Matches


def test_gt_warp_of_a_plane(plane):
    views, _, gt, shift = plane()
    warp, covisible = gt_warp(gt)
    grid = pixel_grid(views.height, views.width)
    assert torch.allclose(warp[0, 2], grid + torch.tensor([shift[0, 2], 0.0]), atol=1e-3)
    x = grid[..., 0] + shift[0, 2]
    assert torch.equal(covisible[0, 2], (x >= 0) & (x <= views.width - 1))
    assert not covisible[1, 1].any()


def test_gt_warp_occlusion(plane):
    views, _, gt, _ = plane()
    gt.depths[1, :, :40] = 0.5  # something in front of the plane in view 1's left part
    _, covisible = gt_warp(gt)
    # pixel u of view 0 lands at u - 12 in view 1: hidden where u - 12 < 40 (and not itself raised)
    assert not covisible[0, 1, :, 12:51].any()
    assert covisible[0, 1, :, 53:].all()


def test_scores_of_the_exact_warp_and_of_a_half_wrong_one(plane):
    _, _, gt, _ = plane()
    warp, covisible = gt_warp(gt)
    n, h, w = gt.depths.shape
    cyc = cycle_error(warp)
    exact = Matches.from_dense(warp, torch.ones(n, n, h, w), cyc)
    s = match_scores(exact, gt)
    assert abs(s["match_precision_2px"] - 100.0) < 1e-6 and abs(s["match_coverage"] - 100.0) < 1e-6
    half = warp.clone()
    half[..., : h // 2, :, 0] += 3.0  # top half 3 px wrong: not within 2 px (cycle error still < 4)
    s = match_scores(Matches.from_dense(half, torch.ones(n, n, h, w), cyc), gt)
    assert abs(s["match_precision_2px"] - 50.0) < 1.0
    low = Matches.from_dense(warp, torch.full((n, n, h, w), 0.05), cyc)  # below ε_DLT
    assert match_scores(Matches.from_dense(warp, torch.ones(n, n, h, w), cyc, exact.pairs[:2]), gt)[
        "match_coverage"] < 50.0  # pairs that were not matched cover nothing
    assert match_scores(low, gt)["match_coverage"] == 0.0


def test_bench_command_over_a_folder_of_scenes(plane, tmp_path, capsys):
    import json

    from ggpt.cli import main
    from ggpt.io.scene import write_scene
    from ggpt.types import Scene

    views, prior, gt, _ = plane(prior_offset=0.05)
    for name in ("a", "b"):
        write_scene(Scene(views, gt, prior), tmp_path / "data" / name)
    out = tmp_path / "out.json"
    assert main(["bench", "matching", "--data", str(tmp_path / "data"), "--json", str(out), "--width", "96"]) == 0
    table = capsys.readouterr().out
    assert "| a |" in table and "| b |" in table and "**mean**" in table
    rows = json.loads(out.read_text())["scenes"]
    assert set(rows) == {"a", "b"}
    assert rows["a"]["match_precision_2px"] > 95 and rows["a"]["match_coverage"] > 50
