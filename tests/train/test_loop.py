import json
import math
import os
import subprocess
import sys
from dataclasses import replace

import pytest
import torch

from ggpt.refine.ggpt_refiner import PreparedScene, sample_training_chunk
from ggpt.refine.patches import PatchConfig
from ggpt.train.data import SamplingConfig, prepare_window
from ggpt.train.loop import TrainConfig, batch_loss, lr_at, train

SMALL = PatchConfig(half_width_frac=0.08, min_guidance=10)


def _cfg(data, **kw) -> TrainConfig:
    base = dict(data=str(data), model="tiny", input="mixed", steps=4, chunks=1, lr=1e-3, warmup=2,
                sampling=SamplingConfig(patches=SMALL), eval_every=0, ckpt_minutes=1e9)
    base.update(kw)
    return TrainConfig(**base)


def test_lr_schedule_warmup_then_cosine():
    cfg = TrainConfig(lr=1.0, warmup=4, steps=14, min_lr_frac=0.1)
    assert [lr_at(s, cfg) for s in range(4)] == [0.25, 0.5, 0.75, 1.0]
    for s in range(4, 15):
        t = (s - 4) / 10
        assert math.isclose(lr_at(s, cfg), 0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * t)), rel_tol=1e-12)
    assert math.isclose(lr_at(14, cfg), 0.1) and lr_at(100, cfg) == lr_at(14, cfg)


def _scaled(prep: PreparedScene, k: float) -> PreparedScene:
    return replace(prep, dense={m: v * k for m, v in prep.dense.items()}, gt=prep.gt * k, link=prep.link * k,
                   guide=prep.guide * k)


def test_loss_does_not_depend_on_the_prior_units_or_a_shrunk_chunk(train_data):
    from ggpt.model.ggpt_net import GGPTNet

    prep = prepare_window(train_data / "000000", "vggt")
    torch.manual_seed(0)
    net = GGPTNet("tiny")
    torch.nn.init.normal_(net.head[-1].weight, std=1e-2)  # a network that moves points
    cfg = _cfg(train_data)
    a = sample_training_chunk(prep, "prior", torch.Generator().manual_seed(1), SMALL)
    b = sample_training_chunk(_scaled(prep, 37.0), "prior", torch.Generator().manual_seed(1), SMALL)
    assert torch.allclose(a.coords, b.coords, atol=1e-5)
    la, sa = batch_loss(net, a, cfg)
    lb, sb = batch_loss(net, b, cfg)
    assert math.isclose(float(la.detach()), float(lb.detach()), rel_tol=5e-3) and sa["err_in"] > 0  # not 37x
    # a chunk shrunk to fit max_points: errors are measured in the scene's nominal chunk, not its own
    tight = replace(SMALL, max_points=a.num_points // 2)
    c = sample_training_chunk(prep, "prior", torch.Generator().manual_seed(1), tight)
    assert c is not None and float(c.scale[0]) < 1
    r_nominal = float(c.half_width[0]) / float(c.scale[0])
    v = c.valid
    err_world = ((c.coords - c.target)[v] * 2 * float(c.half_width[0])).norm(dim=1).mean()
    _, sc = batch_loss(GGPTNet("tiny"), c, cfg)  # untrained: x_hat = coords
    assert math.isclose(sc["err_in"], float(err_world) / (2 * r_nominal), rel_tol=1e-4)


def test_training_reduces_the_error_on_a_fixed_batch(train_data):
    """Learning is wired: a few steps on one repeated chunk bring x_hat closer to the ground truth."""
    from ggpt.model.ggpt_net import GGPTNet

    prep = prepare_window(train_data / "000000", "vggt")
    batch = sample_training_chunk(prep, "prior", torch.Generator().manual_seed(2), SMALL)
    torch.manual_seed(0)
    net = GGPTNet("tiny")
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    cfg = _cfg(train_data)
    first = None
    for _ in range(12):
        loss, st = batch_loss(net, batch, cfg)
        first = first or st
        opt.zero_grad()
        loss.backward()
        opt.step()
    _, last = batch_loss(net, batch, cfg)
    assert last["loss"] < first["loss"] and last["err_out"] < first["err_in"]


def test_resumed_run_repeats_the_loss_curve(train_data, tmp_path):
    straight = train(_cfg(train_data), tmp_path / "a", progress=False)
    first = train(_cfg(train_data), tmp_path / "b", stop_after=2, progress=False)
    assert first["step"] == 2
    with pytest.raises(Exception, match="--resume"):
        train(_cfg(train_data), tmp_path / "b", progress=False)
    second = train(_cfg(train_data), tmp_path / "b", resume=True, progress=False)
    assert second["step"] == 4
    ra = torch.load(tmp_path / "a" / "last.pt", weights_only=False)["rows"]
    rb = torch.load(tmp_path / "b" / "last.pt", weights_only=False)["rows"]
    assert [r["loss"] for r in ra] == [r["loss"] for r in rb]
    assert straight["checksums"] == second["checksums"]
    assert (tmp_path / "b" / "log.csv").read_text().count("\n") == 5 and (tmp_path / "b" / "curves.png").is_file()
    assert (tmp_path / "b" / "final" / "model.safetensors").is_file()


def test_a_run_can_start_from_saved_weights_of_the_same_network(train_data, tmp_path):
    from ggpt.model.checkpoint import load_checkpoint, save_checkpoint
    from ggpt.model.ggpt_net import GGPTNet
    from ggpt.types import ValidationError

    torch.manual_seed(5)
    start = save_checkpoint(GGPTNet("tiny"), tmp_path / "start")
    train(_cfg(train_data, steps=1, lr=0.0, init=str(start)), tmp_path / "run", progress=False)  # lr 0: no move
    got = dict(load_checkpoint(tmp_path / "run" / "final").named_parameters())  # (BatchNorm statistics move)
    want = dict(load_checkpoint(start).named_parameters())
    assert all(torch.equal(got[k], want[k]) for k in want)
    fresh = train(_cfg(train_data, steps=1, lr=0.0), tmp_path / "fresh", progress=False)
    assert fresh["checksums"] != train(_cfg(train_data, steps=1, lr=0.0, init=str(start)), tmp_path / "again",
                                       progress=False)["checksums"]
    with pytest.raises(ValidationError, match="another configuration"):
        train(_cfg(train_data, offset_scale=0.5, init=str(start)), tmp_path / "other", progress=False)


def test_a_trunk_start_returns_its_input_until_trained(train_data, tmp_path):
    from ggpt.model.checkpoint import load_checkpoint, save_checkpoint
    from ggpt.model.ggpt_net import GGPTNet

    torch.manual_seed(6)
    moving = GGPTNet("tiny")
    torch.nn.init.normal_(moving.head[-1].weight, std=1e-2)  # a trained network moves points
    torch.nn.init.normal_(moving.head[-1].bias, std=1e-2)
    start = save_checkpoint(moving, tmp_path / "start")
    train(_cfg(train_data, steps=1, lr=0.0, offset_scale=0.1, init=str(start), init_head="zero"), tmp_path / "run",
          progress=False)
    got = load_checkpoint(tmp_path / "run" / "final")
    assert got.config.offset_scale == 0.1
    head, want = got.head[-1], load_checkpoint(start).head[-1]
    assert torch.count_nonzero(head.weight[:3]) == 0 and torch.count_nonzero(head.bias[:3]) == 0
    assert torch.equal(head.weight[3], want.weight[3]) and torch.equal(head.bias[3], want.bias[3])  # confidence kept
    got.eval()
    coords = torch.rand(50, 3)
    x_hat, _ = got(coords, torch.zeros(50, dtype=torch.bool), coords, torch.zeros(50, dtype=torch.bool),
                   torch.tensor([50]))
    assert torch.equal(x_hat, coords)


def test_a_decision_by_the_clock_is_rank_zeros_on_every_process(tmp_path):
    """A checkpoint falls due by wall time, which each process reads for itself: if rank 1 saw it a
    step later than rank 0, the two would wait for each other's collectives for ever (it happened)."""
    script = tmp_path / "flag.py"
    script.write_text(
        "import torch.distributed as dist\n"
        "from ggpt.train import ddp\n"
        "ddp.init()\n"
        "got = [ddp.agree_flag(flag) for flag in ((ddp.rank() == 0), (ddp.rank() == 1))]\n"
        "print('rank', ddp.rank(), got, flush=True)\n"
        "ddp.finish()\n")
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2", str(script)]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.count("[True, False]") == 2, done.stdout


def test_torchrun_two_processes_stay_in_sync(train_data, tmp_path):
    out = tmp_path / "ddp"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2", "-m", "ggpt.train",
           "--data", str(train_data), "--out", str(out), "--input", "mixed", "--steps", "3", "--chunks", "1",
           "--threads", "1", "--no-progress", "--chunk-frac", "0.08", "--min-guidance", "10",
           "--ckpt-minutes", "0.0005"]  # checkpoints fall due by the clock, near the step time
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads([ln for ln in proc.stdout.splitlines() if ln.startswith("{")][-1])
    a, b = summary["checksums"]
    assert a == b  # identical parameters on both processes after 3 averaged steps
    init = torch.load(out / "last.pt", weights_only=False)
    assert init["step"] == 3 and len(init["rows"]) == 3


def test_dev_evaluation_runs_bench_code_and_an_untrained_network_scores_its_input(train_data, tmp_path):
    import shutil

    from ggpt.model.ggpt_net import GGPTNet
    from ggpt.train.windows import cached_xs_path
    from ggpt.train.loop import DevEvaluator, dev_score

    scene = train_data / "000000"
    cache = tmp_path / "xs"
    path = cached_xs_path(scene, "vggt", cache)
    path.parent.mkdir(parents=True)
    shutil.copyfile(scene / "xs_vggt.pt", path)
    cfg = _cfg(train_data, input="baseline", eval_every=1, eval_data=[str(scene), str(tmp_path / "missing")],
               eval_xs_cache=str(cache))
    ev = DevEvaluator(cfg)
    assert len(ev.cases) == 1  # the scene without a cached X_s is skipped
    torch.manual_seed(0)
    row = ev.evaluate(GGPTNet("tiny"))
    # an untrained network returns its input up to the chunks' float round trip (1e-7 m)
    assert row["auc5_ggpt_baseline"] == pytest.approx(row["auc5_baseline"], abs=1e-3) and "auc5_ggpt" not in row
    assert dev_score(row) == row["auc5_ggpt_baseline"]


def test_draws_made_ahead_by_threads_are_the_draws_made_when_needed(train_data):
    from ggpt.train.data import WindowSet
    from ggpt.train.loop import Draws

    cfg = _cfg(train_data, chunks=2, accum=2, steps=3)
    data = WindowSet(train_data, cfg.sampling)
    inline, ahead = Draws(data, cfg, 0), Draws(data, cfg, 0, threads=2)
    keys = [(s, m, w) for s in range(3) for m in range(2) for w in (2,)] + [(2, 1, 1)]  # last: windows changed
    for key in keys:
        a, b = inline.get(*key), ahead.get(*key)
        assert torch.equal(a.coords, b.coords) and torch.equal(a.offsets, b.offsets)
    assert ahead.ahead == {}  # nothing drawn past the last step
    ahead.close()


def test_a_deadline_ends_the_session_in_time_with_a_checkpoint_and_a_fitted_schedule(train_data, tmp_path,
                                                                                    monkeypatch):
    import time

    monkeypatch.setattr("ggpt.train.loop.FIT_SKIP", 1)
    monkeypatch.setattr("ggpt.train.loop.FIT_STEPS", 2)  # fitted after step 3, however busy the machine is
    saved = []
    start = time.time()
    summary = train(_cfg(train_data, steps=10_000, warmup=50), tmp_path / "run", progress=False,
                    deadline=start + 10, fit_schedule=True, on_save=lambda net, step: saved.append(step))
    took = time.time() - start
    state = torch.load(tmp_path / "run" / "last.pt", weights_only=False)
    assert took < 10 + 10 and 3 <= summary["step"] < 10_000  # the last step and the save may run past it on a loaded machine
    assert state["step"] == summary["step"] and saved[-1] == summary["step"]
    assert 3 < state["config"]["steps"] < 10_000  # the cosine was fitted to the deadline
    # within a factor of two: the other test worker changes the step rate after the fit
    assert abs(state["config"]["steps"] - summary["step"]) <= max(3, summary["step"])


def test_bf16_autocast_keeps_the_loss_of_float32(train_data):
    from ggpt.model.ggpt_net import GGPTNet

    prep = prepare_window(train_data / "000000", "vggt")
    batch = sample_training_chunk(prep, "prior", torch.Generator().manual_seed(3), replace(SMALL, max_points=1500))
    torch.manual_seed(0)
    net = GGPTNet("tiny")
    torch.nn.init.normal_(net.head[-1].weight, std=1e-2)
    full, _ = batch_loss(net, batch, _cfg(train_data))
    half, _ = batch_loss(net, batch, _cfg(train_data, amp="bf16"))
    half, full = half.detach(), full.detach()
    assert half.dtype == torch.float32 and float(half) != float(full)
    assert math.isclose(float(half), float(full), rel_tol=5e-2, abs_tol=5e-3)


def test_dev_reference_rows_are_cached_beside_the_x_s_they_came_from(train_data, tmp_path, monkeypatch):
    import os
    import shutil

    from ggpt.train.loop import cached_reference_rows

    xs = tmp_path / "xs_vggt.pt"
    shutil.copyfile(train_data / "000000" / "xs_vggt.pt", xs)
    calls = []

    def fake(scene, sfm):
        calls.append(1)
        return {"auc5_prior": float(len(calls))}, torch.full((2, 3), float(len(calls)))

    monkeypatch.setattr("ggpt.refine.bench.reference_rows", fake)
    first = cached_reference_rows(None, None, xs)
    again = cached_reference_rows(None, None, xs)
    assert len(calls) == 1 and again[0] == first[0] and torch.equal(again[1], first[1])
    assert (tmp_path / "reference_vggt.pt").is_file()
    os.utime(xs, (1e9, 1e9))  # another X_s: computed again
    assert cached_reference_rows(None, None, xs)[0] == {"auc5_prior": 2.0} and len(calls) == 2
