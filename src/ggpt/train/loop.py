"""The GGPT training loop: Adam with warmup, cosine decay and clipping, accumulation, dev evaluation,
checkpoints that resume exactly, a CSV log, a loss/AUC plot, data-parallel under torchrun.

One optimiser step = ``accum`` micro-batches of ``chunks`` chunks each (per process). The draw of a
micro-batch depends only on (seed, step, micro-batch, rank) and on the windows loaded at the last
checkpoint, so a resumed run repeats the loss curve of an uninterrupted one.

Loss (``ggpt.model.losses.ggpt_loss``, paper eq. 11-13) on errors in units of the scene's nominal
chunk (2 x 0.2 x 3 std(X_s)): unit-cube errors times each chunk's r / r_nominal, so the scale
depends neither on how far a chunk shrank nor on the prior's units. Means over points, so not on
the chunk's size either.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import logging
import math
import os
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch

from ggpt.model.ggpt_net import GGPTNet, ggpt_config
from ggpt.model.losses import LossConfig, ggpt_loss
from ggpt.refine.ggpt_refiner import TrainingBatch
from ggpt.train import ddp
from ggpt.train.data import SamplingConfig, WindowSet
from ggpt.types import ValidationError

log = logging.getLogger(__name__)

STATE_FILE = "last.pt"
LOG_FILE = "log.csv"
DEV_FILE = "dev.csv"
INPUT_CHOICES = ("prior", "baseline", "mixed")


@dataclass
class TrainConfig:
    """Everything a run depends on (saved in the run folder; a resumed run keeps it)."""

    data: str = ""
    model: str = "tiny"
    offset_scale: float = 1.0  # GGPTConfig.offset_scale of the network trained
    input: str = "prior"  # "prior", "baseline" or "mixed" (each chunk draws one of the two)
    steps: int = 2000
    chunks: int = 2  # chunks per micro-batch (per process)
    accum: int = 1  # micro-batches per optimiser step
    lr: float = 3e-4
    min_lr_frac: float = 0.1  # cosine decay to lr * min_lr_frac at ``steps``
    warmup: int = 50  # linear warmup steps
    weight_decay: float = 0.0
    clip: float = 1.0  # gradient norm clipping
    loss: LossConfig = field(default_factory=lambda: LossConfig(alpha=0.2, lambda_id=0.1))
    sampling: SamplingConfig = field(default_factory=SamplingConfig)
    seed: int = 0
    device: str = "cpu"
    eval_every: int = 100  # steps between dev evaluations (0: never)
    eval_data: list[str] = field(default_factory=list)  # dev scene folders
    eval_xs_cache: str = ""  # where their cached X_s live (``train.windows.cache_scene_xs``)
    ckpt_minutes: float = 5.0  # wall minutes between checkpoints
    ckpt_every: int = 0  # also every this many steps (0: only by time)
    # a ``save_checkpoint`` folder (e.g. the shipped weights) the network starts from, with a fresh
    # optimiser and schedule; its architecture must be this run's (model and offset_scale)
    init: str = ""
    # "zero": take the trunk of ``init`` but start the head's offset rows at zero, so the untrained
    # network returns its input (a residual on ``--input baseline``); offset_scale may then differ
    init_head: str = "keep"
    # how the steps run (none changes what a step computes, up to rounding): bf16 autocast of the
    # network on CUDA, torch.compile, activation recomputation (saves memory, costs a third more forward)
    amp: str = "none"  # "none" or "bf16"
    compile: bool = False
    activation_checkpointing: bool = True
    prefetch: int = 0  # threads that draw the next steps' micro-batches while the network runs

    def modes(self) -> tuple[str, ...]:
        return ("prior", "baseline") if self.input == "mixed" else (self.input,)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> TrainConfig:
        from ggpt.refine.patches import PatchConfig

        d = dict(d)
        d["loss"] = LossConfig(**d["loss"])
        s = dict(d["sampling"])
        s["patches"] = PatchConfig(**s["patches"])
        d["sampling"] = SamplingConfig(**s)
        return cls(**d)


def lr_at(step: int, cfg: TrainConfig) -> float:
    """Learning rate of optimiser step ``step`` (0-based): linear warmup, then cosine to min_lr_frac."""
    if step < cfg.warmup:
        return cfg.lr * (step + 1) / cfg.warmup
    t = min(1.0, (step - cfg.warmup) / max(1, cfg.steps - cfg.warmup))
    return cfg.lr * (cfg.min_lr_frac + (1 - cfg.min_lr_frac) * 0.5 * (1 + math.cos(math.pi * t)))


def batch_loss(net: torch.nn.Module, batch: TrainingBatch, cfg: TrainConfig) -> tuple[torch.Tensor, dict]:
    """The scale-free loss of a batch and its terms (see the module docstring)."""
    dev = torch.device(cfg.device)
    with torch.autocast(dev.type, dtype=torch.bfloat16, enabled=cfg.amp == "bf16"):
        x_hat, conf = net(batch.coords.to(dev), batch.is_guidance.to(dev), batch.link.to(dev),
                          batch.has_link.to(dev), batch.offsets.to(dev))
    x_hat, conf = x_hat.float(), conf.float()  # the loss in float32
    s = batch.scale.to(dev)[:, None]
    target, link = batch.target.to(dev) * s, batch.link.to(dev) * s
    terms = ggpt_loss(x_hat * s, conf, target, batch.valid.to(dev), link, batch.has_link.to(dev), cfg.loss)
    with torch.no_grad():
        v = batch.valid.to(dev)
        err_in = torch.linalg.vector_norm((batch.coords.to(dev) * s - target)[v], dim=1).mean()
        err_out = torch.linalg.vector_norm((x_hat * s - target)[v], dim=1).mean()
    return terms.total, {"loss": float(terms.total.detach()), "loss_conf": float(terms.conf.detach()),
                         "loss_id": float(terms.identity.detach()),
                         "err_in": float(err_in), "err_out": float(err_out), "conf_mean": float(conf.detach().mean()),
                         "points": batch.num_points}


def step_generator(cfg: TrainConfig, step: int, micro: int, rank: int) -> torch.Generator:
    """The sampling generator of one micro-batch: a function of (seed, step, micro, rank) only."""
    return torch.Generator().manual_seed(((cfg.seed * 1_000_003 + step) * 97 + micro) * 131 + rank)


class Run:
    """A training run in a folder: state, logs, checkpoints.

    Files: ``config.json`` (the ``TrainConfig``), ``last.pt`` (model, optimiser, step, windows in
    use, log rows; written atomically), ``log.csv`` (one row per step), ``dev.csv`` (one row per
    evaluation), ``best/`` (the best dev checkpoint, ``ggpt.model.checkpoint`` format, with
    ``train.json``), ``curves.png``.
    """

    def __init__(self, out: str | Path, cfg: TrainConfig, resume: bool) -> None:
        self.out = Path(out)
        self.rank, self.world = ddp.rank(), ddp.world_size()
        state_path = self.out / STATE_FILE
        if resume and state_path.is_file():
            self.state = torch.load(state_path, weights_only=False)
            saved = TrainConfig.from_dict(self.state["config"])
            if saved.data != cfg.data or saved.input != cfg.input or saved.model != cfg.model:
                raise ValidationError(f"ggpt train --resume: {state_path} was a run on {saved.data} "
                                      f"(model {saved.model}, input {saved.input}); got {cfg.data} "
                                      f"(model {cfg.model}, input {cfg.input})")
            # a resumed run may be extended, and evaluated or checkpointed at another cadence (none of
            # which changes its training trajectory)
            for key in ("steps", "eval_every", "eval_data", "eval_xs_cache", "ckpt_minutes", "ckpt_every", "device",
                        "amp", "compile", "activation_checkpointing", "prefetch"):
                setattr(saved, key, getattr(cfg, key))
            self.cfg = saved
        else:
            if state_path.is_file() and self.rank == 0:
                raise ValidationError(f"ggpt train: {state_path} exists; pass --resume to continue that run or "
                                      f"choose another --out")
            self.state = None
            self.cfg = cfg
        if self.rank == 0:
            self.out.mkdir(parents=True, exist_ok=True)
            (self.out / "config.json").write_text(json.dumps(self.cfg.to_dict(), indent=1))

    def save(self, net, opt, step: int, windows: int, rows: list, dev_rows: list, best: dict, hours: float) -> None:
        if self.rank != 0:
            return
        state = {"config": self.cfg.to_dict(), "model": net.state_dict(), "optimizer": opt.state_dict(),
                 "step": step, "windows": windows, "rows": rows, "dev_rows": dev_rows, "best": best,
                 "hours": hours, "torch_rng": torch.get_rng_state()}
        tmp = self.out / (STATE_FILE + ".tmp")
        torch.save(state, tmp)
        tmp.replace(self.out / STATE_FILE)
        write_csv(self.out / LOG_FILE, rows)
        write_csv(self.out / DEV_FILE, dev_rows)
        plot_curves(self.out / "curves.png", rows, dev_rows)


def write_csv(path: Path, rows: list[dict]) -> None:
    if not rows:
        return
    keys = list(dict.fromkeys(k for r in rows for k in r))
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, keys)
        w.writeheader()
        w.writerows(rows)


def plot_curves(path: Path, rows: list[dict], dev_rows: list[dict]) -> None:
    """Training loss (and its running mean) and dev AUC@5 against steps."""
    if not rows:
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    steps = [r["step"] for r in rows]
    loss = [r["loss"] for r in rows]
    a.plot(steps, loss, lw=0.5, alpha=0.4, label="loss")
    k = max(1, len(loss) // 20)
    run = [sum(loss[max(0, i - k + 1):i + 1]) / len(loss[max(0, i - k + 1):i + 1]) for i in range(len(loss))]
    a.plot(steps, run, label=f"running mean ({k})")
    ratio = [r["err_out"] / max(r["err_in"], 1e-12) for r in rows]
    a2 = a.twinx()
    a2.plot(steps, ratio, color="tab:green", lw=0.5, alpha=0.5)
    a2.set_ylabel("error out / in (train)", color="tab:green")
    a.set_xlabel("step")
    a.set_ylabel("loss")
    a.legend(loc="upper right")
    if dev_rows:
        ds = [r["step"] for r in dev_rows]
        for key in [k for k in dev_rows[0] if k.startswith("auc5_")]:
            b.plot(ds, [r[key] for r in dev_rows], marker="o", label=key)
        b.legend()
    else:
        b.text(0.5, 0.5, "no dev evaluation in this run (--dev)", ha="center", va="center", transform=b.transAxes)
    b.set_xlabel("step")
    b.set_ylabel("dev AUC@5 cm (mean over scenes)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def train(cfg: TrainConfig, out: str | Path, resume: bool = False, stop_after: int | None = None,
          progress: bool = True, deadline: float | None = None, fit_schedule: bool = False,
          on_save: Callable[[GGPTNet, int], None] | None = None) -> dict:
    """Train (or resume) a run; returns a summary (steps, hours, best dev numbers).

    Args:
        cfg: the run's configuration (a resumed run keeps its saved one, except steps and cadences).
        out: the run folder.
        stop_after: end this session after this many optimiser steps (a checkpoint is written),
            as if the process were stopped there.
        deadline: a ``time.time()`` by which this session ends, its last checkpoint and (with dev
            scenes) a last dev evaluation included; measured step, evaluation and save times decide.
        fit_schedule: with ``deadline``, set ``steps`` (the cosine's length) to the steps that fit
            before it, once the first steps are timed (within the warmup, whose rate ignores ``steps``).
        on_save: called on rank 0 with the network and the step after every checkpoint.
    """

    ddp.init()
    run = Run(out, cfg, resume)
    cfg = run.cfg
    if cfg.input not in INPUT_CHOICES:
        raise ValidationError(f"ggpt train: --input must be one of {INPUT_CHOICES}, got {cfg.input!r}")
    if cfg.init_head not in ("keep", "zero"):
        raise ValidationError(f"ggpt train: --init-head must be keep or zero, got {cfg.init_head!r}")
    if cfg.amp not in ("none", "bf16"):
        raise ValidationError(f"ggpt train: --amp must be none or bf16, got {cfg.amp!r}")
    torch.manual_seed(cfg.seed)
    net = GGPTNet(dataclasses.replace(ggpt_config(cfg.model), offset_scale=cfg.offset_scale),
                  activation_checkpointing=cfg.activation_checkpointing).to(cfg.device)
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    data = WindowSet(cfg.data, cfg.sampling)
    step, rows, dev_rows, best, hours = 0, [], [], {}, 0.0
    windows = len(data.scenes)
    if run.state is None and cfg.init:
        _warm_start(net, cfg.init, zero_offsets=cfg.init_head == "zero")
    if run.state is not None:
        net.load_state_dict(run.state["model"])
        opt.load_state_dict(run.state["optimizer"])
        step, windows = run.state["step"], run.state["windows"]
        rows, dev_rows, best, hours = run.state["rows"], run.state["dev_rows"], run.state["best"], run.state["hours"]
        torch.set_rng_state(run.state["torch_rng"])
        log.info("resumed %s at step %d (%d windows)", out, step, windows)
    ddp.broadcast_parameters(net)
    forward = torch.compile(net, dynamic=True) if cfg.compile else net
    clock = _Clock(deadline)
    evaluator = DevEvaluator(cfg) if (cfg.eval_every and cfg.eval_data and run.rank == 0) else None
    if evaluator is not None and (not dev_rows or dev_rows[-1].get("scenes") != evaluator.names):
        if dev_rows:
            log.info("dev scenes changed (%s -> %s): evaluating at step %d", dev_rows[-1].get("scenes"),
                     evaluator.names, step)
            best = {}
        with clock.timing("eval"):
            dev_rows.append({"step": step, **evaluator.evaluate(net)})
        best = _maybe_best(run, net, dev_rows[-1], best, step, hours, windows, data)
    t_session, t_ckpt = time.time(), time.time()
    bar = None
    if progress and run.rank == 0:
        from tqdm import tqdm

        bar = tqdm(total=cfg.steps, initial=step, desc="ggpt train", dynamic_ncols=True)
    session_steps = 0
    draws = Draws(data, cfg, run.rank, cfg.prefetch)
    while step < cfg.steps:
        t0 = time.perf_counter()
        for g in opt.param_groups:
            g["lr"] = lr_at(step, cfg)
        net.train()
        opt.zero_grad(set_to_none=True)
        stats: dict = {}
        draws.waited_s = 0.0
        for micro in range(cfg.accum):
            batch = draws.get(step, micro, windows)
            loss, st = batch_loss(forward, batch, cfg)
            (loss / cfg.accum).backward()
            for k, v in st.items():
                stats[k] = stats.get(k, 0.0) + v / (1 if k == "points" else cfg.accum)
        ddp.average_gradients(net)
        gnorm = float(torch.nn.utils.clip_grad_norm_(net.parameters(), cfg.clip))
        opt.step()
        step += 1
        session_steps += 1
        dt = time.perf_counter() - t0
        clock.add("step", dt, skip=session_steps <= FIT_SKIP)
        stats = ddp.average_stats(stats)
        rows.append({"step": step, "lr": lr_at(step - 1, cfg), "grad_norm": gnorm, "seconds": dt, "draw_s": draws.waited_s,
                     "points_per_s": stats["points"] * run.world / dt, **stats})
        if bar is not None:
            bar.update(1)
            bar.set_postfix(loss=f"{stats['loss']:.4f}", ratio=f"{stats['err_out'] / max(stats['err_in'], 1e-12):.3f}")
        if fit_schedule and deadline is not None and session_steps == FIT_SKIP + FIT_STEPS:
            cfg.steps = step + clock.steps_left(cfg, evaluator is not None)
            run.cfg.steps = cfg.steps
            draws.steps = cfg.steps
            log.info("ggpt train: %.3f s a step; the schedule ends at step %d, before the deadline",
                     clock.mean("step"), cfg.steps)
            if bar is not None:
                bar.total = cfg.steps
        elapsed_h = hours + (time.time() - t_session) / 3600
        if evaluator is not None and step % cfg.eval_every == 0 and not clock.late(evaluator is not None):
            with clock.timing("eval"):
                dev_rows.append({"step": step, **evaluator.evaluate(net)})
            log.info("dev at step %d: %s", step, {k: v for k, v in dev_rows[-1].items() if k != "step"})
            best = _maybe_best(run, net, dev_rows[-1], best, step, elapsed_h, windows, data)
        late = ddp.agree_flag(clock.late(evaluator is not None))
        done = step >= cfg.steps or (stop_after is not None and session_steps >= stop_after) or late
        in_time = deadline is None or time.time() + clock.mean("eval") + clock.mean("save", 1.0) < deadline
        if done and evaluator is not None and dev_rows[-1]["step"] != step and in_time:  # the last weights' score
            dev_rows.append({"step": step, **evaluator.evaluate(net)})
            best = _maybe_best(run, net, dev_rows[-1], best, step, elapsed_h, windows, data)
        due = ddp.agree_flag((time.time() - t_ckpt) / 60 >= cfg.ckpt_minutes
                             or bool(cfg.ckpt_every and step % cfg.ckpt_every == 0))
        if due or done:
            if not done:
                windows = ddp.agree_windows(data.refresh() if run.rank == 0 else 0)
                if run.rank != 0:
                    data.refresh()
            with clock.timing("save"):
                run.save(net, opt, step, windows, rows, dev_rows, best, elapsed_h)
                if on_save is not None and run.rank == 0:
                    on_save(net, step)
            t_ckpt = time.time()
        if done:
            break
    draws.close()
    if bar is not None:
        bar.close()
    hours += (time.time() - t_session) / 3600
    checksums = ddp.gather_floats(ddp.parameter_checksum(net))
    if run.rank == 0:
        from ggpt.model.checkpoint import save_checkpoint

        save_checkpoint(net, run.out / "final")
        _write_train_json(run.out / "final", cfg, step, hours, windows, data, dev_rows[-1] if dev_rows else {})
    return {"step": step, "hours": hours, "best": best, "windows": windows, "checksums": checksums,
            "final_loss": rows[-1]["loss"] if rows else None}


FIT_SKIP, FIT_STEPS = 2, 8  # steps not timed (allocator and compile warm-up), then steps timed to fit the schedule


class _Clock:
    """Seconds that steps, evaluations and saves took in this session, and the deadline they must meet."""

    def __init__(self, deadline: float | None) -> None:
        self.deadline = deadline
        self.seconds: dict[str, list[float]] = {"step": [], "eval": [], "save": []}

    def add(self, what: str, seconds: float, skip: bool = False) -> None:
        if not skip:
            self.seconds[what].append(seconds)

    @contextmanager
    def timing(self, what: str):
        t = time.perf_counter()
        yield
        self.add(what, time.perf_counter() - t)

    def mean(self, what: str, default: float = 0.0) -> float:
        s = self.seconds[what]
        return sum(s) / len(s) if s else default

    def reserve(self, evaluates: bool) -> float:
        """Seconds to keep for the end: two steps (one may run long), a save and, with dev scenes, an evaluation."""
        return 2 * self.mean("step") + self.mean("save", 1.0) + (self.mean("eval") if evaluates else 0.0)

    def late(self, evaluates: bool) -> bool:
        return self.deadline is not None and time.time() + self.reserve(evaluates) >= self.deadline

    def steps_left(self, cfg: TrainConfig, evaluates: bool) -> int:
        """Steps that fit before the deadline at the measured rates, evaluations and saves included."""
        left = self.deadline - time.time() - self.reserve(evaluates)
        left -= self.mean("save", 1.0) * left / 60 / max(cfg.ckpt_minutes, 1e-3)
        per_step = self.mean("step") + (self.mean("eval") / cfg.eval_every if evaluates and cfg.eval_every else 0.0)
        return max(1, int(left / max(per_step, 1e-6)))


class Draws:
    """The micro-batches of the coming steps, drawn ahead by ``threads`` threads (0: each when needed).

    A draw depends only on (seed, step, micro-batch, rank) and the window count, so one made ahead is
    the one made when needed; draws made ahead for another window count are dropped.
    """

    def __init__(self, data: WindowSet, cfg: TrainConfig, rank: int, threads: int = 0) -> None:
        self.data, self.cfg, self.rank, self.steps = data, cfg, rank, cfg.steps
        self.pool = ThreadPoolExecutor(threads) if threads > 0 else None
        self.depth = threads + 1
        self.ahead: dict[tuple[int, int, int], Future] = {}
        self.waited_s = 0.0

    def draw(self, step: int, micro: int, windows: int) -> TrainingBatch:
        return self.data.sample(self.cfg.chunks, self.cfg.modes(), step_generator(self.cfg, step, micro, self.rank),
                                windows)

    def get(self, step: int, micro: int, windows: int) -> TrainingBatch:
        """The draw of (step, micro-batch); ``waited_s`` adds the seconds the caller waited for it."""
        t = time.perf_counter()
        try:
            return self._get(step, micro, windows)
        finally:
            self.waited_s += time.perf_counter() - t

    def _get(self, step: int, micro: int, windows: int) -> TrainingBatch:
        if self.pool is None:
            return self.draw(step, micro, windows)
        ready = self.ahead.pop((step, micro, windows), None)
        for key in [k for k in self.ahead if k[2] != windows or k[:2] < (step, micro)]:
            self.ahead.pop(key).cancel()
        s, m = step, micro
        for _ in range(self.depth):
            s, m = (s + 1, 0) if m + 1 == self.cfg.accum else (s, m + 1)
            if s >= self.steps:
                break
            if (s, m, windows) not in self.ahead:
                self.ahead[(s, m, windows)] = self.pool.submit(self.draw, s, m, windows)
        return ready.result() if ready is not None else self.draw(step, micro, windows)

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown(wait=True, cancel_futures=True)


def _warm_start(net: GGPTNet, folder: str, zero_offsets: bool = False) -> None:
    """Load the weights of a ``save_checkpoint`` folder into ``net``, whose config must be the folder's.

    With ``zero_offsets`` the rows of the head's last layer that make the offsets δ start at zero
    (the confidence row is kept), so the network returns its input until it learns otherwise, and
    ``offset_scale`` (which only scales δ) may differ from the folder's.
    """
    from ggpt.model.checkpoint import load_checkpoint

    start = load_checkpoint(folder)
    mine, theirs = net.config.to_dict(), start.config.to_dict()
    ignored = {"offset_scale"} if zero_offsets else set()
    diff = sorted(k for k in mine if k not in ignored and mine[k] != theirs.get(k))
    if diff:
        raise ValidationError(f"ggpt train --init: {folder} is a network of another configuration "
                              f"(differs in {diff}); expected --config and --offset-scale to match it")
    own = net.state_dict()
    net.load_state_dict({k: v.to(dtype=own[k].dtype) for k, v in start.state_dict().items()})
    if zero_offsets:
        with torch.no_grad():
            net.head[-1].weight[:3].zero_()
            net.head[-1].bias[:3].zero_()
    log.info("started from the weights in %s", folder)


def _write_train_json(folder: Path, cfg: TrainConfig, step: int, hours: float, windows: int, data: WindowSet,
                      dev: dict) -> None:
    info = {"input": cfg.input, "model": cfg.model, "steps": step, "hours": round(hours, 3),
            "windows": data.names[:windows], "data": cfg.data, "dev": dev, "config": cfg.to_dict()}
    (folder / "train.json").write_text(json.dumps(info, indent=1))


def _maybe_best(run: Run, net, dev: dict, best: dict, step: int, hours: float, windows: int, data: WindowSet) -> dict:
    """Keep ``best/`` at the evaluation with the highest dev AUC@5 of the run's GGPT inputs."""
    key = dev_score(dev)
    if key is None or (best and best.get("score", -1) >= key):
        return best
    from ggpt.model.checkpoint import save_checkpoint

    save_checkpoint(net, run.out / "best")
    _write_train_json(run.out / "best", run.cfg, step, hours, windows, data, dev)
    return {"score": key, "step": step, **dev}


def dev_score(dev: dict) -> float | None:
    """The number ``best/`` maximises: the mean of the GGPT dev AUC@5 columns."""
    vals = [v for k, v in dev.items() if k.startswith("auc5_ggpt") and isinstance(v, float)]
    return sum(vals) / len(vals) if vals else None


class DevEvaluator:
    """Dev-split AUC@5/10 of the network through ``ggpt bench refine``'s code (``refine.bench``).

    The scenes' X_s come from the cache (``train.windows.cache_scene_xs``); the prior and
    baseline columns are computed once.
    """

    def __init__(self, cfg: TrainConfig) -> None:
        from ggpt.io.scene import read_scene
        from ggpt.train.windows import cached_xs_path, load_sfm

        self.cfg = cfg
        self.cases = []
        for root in cfg.eval_data:
            path = cached_xs_path(root, "vggt", cfg.eval_xs_cache)
            if not path.is_file():
                log.warning("dev evaluation: no cached X_s for %s (%s); skipped", root, path)
                continue
            scene = read_scene(root)
            sfm = load_sfm(path)
            row, baseline = cached_reference_rows(scene, sfm, path)
            self.cases.append((scene, sfm, row, baseline))
        self.names = " ".join(str(Path(c[0].root).relative_to(Path(c[0].root).parents[1])) for c in self.cases)
        if not self.cases:
            raise ValidationError(f"ggpt train: none of the dev scenes {cfg.eval_data} has a cached X_s under "
                                  f"{cfg.eval_xs_cache}")

    def evaluate(self, net) -> dict:
        from ggpt.refine.bench import bench_config, ggpt_rows

        net.eval()
        out: dict[str, float] = {}
        config = dataclasses.replace(bench_config(), device=self.cfg.device)
        for scene, sfm, ref, baseline in self.cases:
            row = dict(ref)
            row.update(ggpt_rows(scene, sfm, net, net, config, baseline, inputs=self.cfg.modes()))
            for k, v in row.items():
                if k.startswith("auc"):
                    out[k] = out.get(k, 0.0) + v / len(self.cases)
        net.train()
        return {"scenes": self.names, **out}


def cached_reference_rows(scene, sfm, xs_path: Path) -> tuple[dict, torch.Tensor]:
    """``refine.bench.reference_rows`` of a dev scene, read from (or written to) ``reference_<profile>.pt``
    beside its cached X_s while that X_s (its mtime) and the baseline's defaults are those they came from."""
    from ggpt.refine import bench
    from ggpt.refine.baseline import BaselineConfig

    xs_path = Path(xs_path)
    cache = xs_path.with_name(xs_path.name.replace("xs_", "reference_", 1))
    key = {"xs_mtime": xs_path.stat().st_mtime, "baseline": repr(BaselineConfig())}
    if cache.is_file():
        d = torch.load(cache, weights_only=False)
        if d.get("key") == key:
            return d["row"], d["baseline"]
    row, baseline = bench.reference_rows(scene, sfm)
    tmp = cache.with_suffix(".tmp")
    torch.save({"key": key, "row": row, "baseline": baseline}, tmp)
    tmp.replace(cache)
    return row, baseline


def configure_threads(processes: int) -> int:
    """Torch threads for this process (``ggpt.runtime`` policy: processes x threads <= free cores)."""
    try:
        from ggpt.runtime import configure_threads as conf

        return conf(processes)
    except ImportError:
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
        n = int(os.environ.get("OMP_NUM_THREADS", "0") or 0) or max(1, cores // processes)
        torch.set_num_threads(n)
        return n
