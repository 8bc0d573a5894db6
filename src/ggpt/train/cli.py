"""``ggpt train`` and ``python -m ggpt.train`` (also under ``torchrun --nproc_per_node K -m ggpt.train``)."""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", default="tiny", help="GGPTNet configuration (tiny, base)")
    p.add_argument("--data", type=Path, required=True, help="training windows (`ggpt synth train --xs`)")
    p.add_argument("--out", type=Path, required=True, help="run folder")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")
    p.add_argument("--init", type=Path, default=None,
                   help="start a new run from these weights (a checkpoint folder, e.g. src/ggpt/weights/ggpt-tiny)")
    p.add_argument("--init-head", default="keep", choices=["keep", "zero"],
                   help="zero: start the head's offset rows of --init at zero (the untrained network returns "
                        "its input: a residual, e.g. on --input baseline); --offset-scale may then differ")
    p.add_argument("--input", default="prior", choices=["prior", "baseline", "mixed"],
                   help="dense input: the aligned prior (paper), the classical baseline's output, or both")
    p.add_argument("--device", default="cpu", help="cpu or cuda")
    p.add_argument("--steps", type=int, default=2000, help="optimiser steps in all")
    p.add_argument("--chunks", type=int, default=2, help="chunks per micro-batch and process")
    p.add_argument("--accum", type=int, default=1, help="micro-batches per optimiser step")
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--warmup", type=int, default=50)
    p.add_argument("--clip", type=float, default=1.0)
    p.add_argument("--offset-scale", type=float, default=1.0,
                   help="scale of the network's offsets (GGPTConfig.offset_scale; e.g. 0.02 for a residual)")
    p.add_argument("--lambda-id", type=float, default=0.1, help="λ_id, weight of the identity term")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--chunk-frac", type=float, default=0.2, help="chunk half-width r / R (paper 0.2)")
    p.add_argument("--min-guidance", type=int, default=100, help="chunks with fewer X_s points are skipped (paper 100)")
    p.add_argument("--dev", nargs="*", type=Path, default=None,
                   help="dev scene folders evaluated every --eval-every steps (needs --xs-cache)")
    p.add_argument("--xs-cache", type=Path, default=None, help="cached X_s of the dev scenes")
    p.add_argument("--eval-every", type=int, default=100)
    p.add_argument("--ckpt-minutes", type=float, default=5.0)
    p.add_argument("--ckpt-every", type=int, default=0, help="also checkpoint every N steps")
    p.add_argument("--stop-after", type=int, default=None, help="end this session after N steps (resumable)")
    p.add_argument("--threads", type=int, default=None, help="torch threads per process (default: free cores)")
    p.add_argument("--minutes", type=float, default=None,
                   help="end this session after this many wall minutes (last checkpoint and dev evaluation "
                        "included) and fit the schedule (--steps) to them")
    p.add_argument("--amp", default="none", choices=["none", "bf16"], help="bf16 autocast of the network (CUDA)")
    p.add_argument("--compile", action="store_true", help="torch.compile the network (dynamic shapes)")
    p.add_argument("--no-recompute", action="store_true",
                   help="keep activations instead of recomputing them in the backward pass (faster, more memory)")
    p.add_argument("--prefetch", type=int, default=0, help="threads drawing the next steps' chunks ahead")
    p.add_argument("--no-progress", action="store_true")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train GGPT on windows with real-SfM guidance (resumable, torchrun-ready)")
    add_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ggpt.refine.patches import PatchConfig
    from ggpt.train import ddp
    from ggpt.train.loop import TrainConfig, configure_threads, train

    if args.threads is not None:
        import torch

        torch.set_num_threads(args.threads)
        threads = args.threads
    else:
        threads = configure_threads(ddp.world_size())
    if args.dev and args.xs_cache is None:
        raise SystemExit("ggpt train: --dev needs --xs-cache (the dev scenes' cached X_s)")
    cfg = TrainConfig(data=str(args.data), model=args.config, offset_scale=args.offset_scale,
                      input=args.input, steps=args.steps, chunks=args.chunks,
                      accum=args.accum, lr=args.lr, warmup=args.warmup, clip=args.clip, seed=args.seed,
                      device=args.device, eval_every=args.eval_every if args.dev else 0,
                      eval_data=[str(p) for p in args.dev or []], eval_xs_cache=str(args.xs_cache or ""),
                      ckpt_minutes=args.ckpt_minutes, ckpt_every=args.ckpt_every, init=str(args.init or ""),
                      init_head=args.init_head, amp=args.amp, compile=args.compile,
                      activation_checkpointing=not args.no_recompute, prefetch=args.prefetch)
    cfg.loss.lambda_id = args.lambda_id
    cfg.sampling.patches = PatchConfig(half_width_frac=args.chunk_frac, min_guidance=args.min_guidance)
    logging.getLogger(__name__).info("ggpt train: %d process(es) x %d thread(s)", ddp.world_size(), threads)
    deadline = None if args.minutes is None else time.time() + 60 * args.minutes
    summary = train(cfg, args.out, resume=args.resume, stop_after=args.stop_after, progress=not args.no_progress,
                    deadline=deadline, fit_schedule=deadline is not None)
    ddp.finish()
    if ddp.rank() == 0:
        print(json.dumps({k: v for k, v in summary.items() if k != "best"} | {"best": summary["best"]}, default=str))
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m ggpt.train", description=__doc__.splitlines()[0])
    add_arguments(parser)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    from ggpt.types import ValidationError

    try:
        return run(args)
    except (ValidationError, FileNotFoundError) as exc:
        print(f"ggpt train: error: {exc}", file=sys.stderr)
        return 1
