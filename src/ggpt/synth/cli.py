"""Commands ``ggpt synth {benchmark,train,sample,gallery}`` and ``ggpt import``."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from ggpt.prior.simulated import PROFILES

HOLOLENS = Path(__file__).resolve().parents[4] / "shared" / "data" / "hololens-000"
SAMPLE_SEED = 20260301
GALLERY_SEQUENCES = {"indoor": 5, "outdoor": 0, "object": 0}  # benchmark sequences shown (8-view splits)


def register(sub: argparse._SubParsersAction) -> None:
    synth = sub.add_parser("synth", help="the synthetic world: benchmark suite, training set, sample scene, gallery")
    ss = synth.add_subparsers(dest="synth", metavar="SUBCOMMAND", required=True)

    p = ss.add_parser("benchmark", help="write the fixed benchmark splits and the prior calibration table")
    p.add_argument("--out", type=Path, required=True, help="output folder (outside the repository)")
    p.add_argument("--sequences", type=int, default=None, help="sequences per split (default 8; long: 1)")
    p.add_argument("--full", action="store_true", help="32 sequences per split, as in the paper")
    p.add_argument("--families", nargs="+", default=None,
                   help="families of a bench or dev split (default indoor outdoor object; also ring, realistic)")
    p.add_argument("--views", nargs="+", type=int, default=None,
                   help="views per sequence (default 4 8 16; long: 32 50 100, the shorter ones prefixes of the longest)")
    p.add_argument("--hololens", type=Path, default=HOLOLENS, help="real RGB-D sequence for the hololens-N splits")
    p.add_argument("--no-hololens", action="store_true", help="skip the real-image splits")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--split", choices=["bench", "dev", "ring", "realistic", "long", "long-dev"], default="bench",
                   help="'ring' / 'realistic': the object-ring and the photometric evaluation splits (no hololens); "
                        "'dev' draws disjoint seeds: a set to tune thresholds on, never the evaluation splits; "
                        "'long' (only when asked): indoor and outdoor walk-through sequences for scaling; "
                        "'long-dev': walks from the dev seed stream, to tune pair selection on")
    p.set_defaults(func=run_benchmark)

    p = ss.add_parser("train", help="write training windows (indoor and object, 4 to 16 views, every prior profile) "
                                    "with X_s from the real SfM stage cached beside each; sharded and resumable")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--num", type=int, required=True, help="total number of windows over all shards")
    p.add_argument("--shard", default="0/1", help="K/M: make the windows with index %% M == K")
    p.add_argument("--workers", type=int, default=1, help="processes (each runs the SfM stage on one thread)")
    p.add_argument("--families", nargs="+", default=["indoor", "object"])
    p.add_argument("--profiles", nargs="+", default=["vggt", "pi3", "mapanything"], choices=list(PROFILES))
    p.add_argument("--views", nargs=2, type=int, default=[4, 16], metavar=("MIN", "MAX"))
    p.add_argument("--no-xs", action="store_true", help="render only; no SfM X_s (the old indoor-only set)")
    p.add_argument("--eval-scenes", nargs="*", type=Path, default=[],
                   help="existing scene folders (dev split) whose X_s to cache too, under --xs-cache")
    p.add_argument("--xs-cache", type=Path, default=None, help="cache folder for the --eval-scenes X_s")
    p.set_defaults(func=run_train)

    p = ss.add_parser("sample", help="write the small embedded sample scene (6 indoor views)")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--views", type=int, default=6)
    p.set_defaults(func=run_sample)

    p = ss.add_parser("gallery", help="a PNG page: one scene per family, views, depth and prior error")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--bench", type=Path, default=None,
                   help="read the scenes from a `ggpt synth benchmark` folder instead of rendering them")
    p.add_argument("--hololens", type=Path, default=HOLOLENS)
    p.set_defaults(func=run_gallery)

    p = sub.add_parser("import", help="turn an RGB-D sequence with poses into N-view scene folders with priors")
    p.add_argument("source", type=Path, help="folder with images/, depth/ (uint16 mm PNG), poses.txt (c2w), K.txt")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--views", type=int, nargs="+", default=[8], help="views per window (one folder per N)")
    p.add_argument("--stride", type=int, default=1, help="frames between consecutive views of a window")
    p.add_argument("--windows", type=int, default=8, help="windows per N, evenly spaced along the sequence")
    p.add_argument("--profiles", nargs="+", default=list(PROFILES), choices=list(PROFILES))
    p.set_defaults(func=run_import)


def run_benchmark(args: argparse.Namespace) -> int:
    from ggpt.synth.bench import (LONGS, STREAMS, VIEW_COUNTS, benchmark_jobs, calibration, calibration_stem,
                                  calibration_table, merge_calibration, run_jobs, split_families)
    from ggpt.synth.long import LONG_VIEWS

    long = args.split in LONGS
    sequences = 32 if args.full else args.sequences if args.sequences is not None else 1 if long else 8
    views = tuple(args.views) if args.views is not None else LONG_VIEWS if long else VIEW_COUNTS
    families = split_families(args.split, None if args.families is None else tuple(args.families))
    hololens = None if args.no_hololens or args.split not in STREAMS else args.hololens
    if hololens is not None and not hololens.exists():
        raise FileNotFoundError(f"real sequence {hololens} does not exist (pass --no-hololens to skip it)")
    t0 = time.time()
    jobs = benchmark_jobs(args.out, sequences, hololens, families, views, args.split)
    results = run_jobs(jobs, args.workers, "benchmark")
    stem = calibration_stem(families)
    old = args.out / f"{stem}.json"
    cal = merge_calibration(json.loads(old.read_text()).get("splits", {}) if old.exists() else {}, calibration(results))
    wall = time.time() - t0
    table = calibration_table(cal)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"{stem}.json").write_text(json.dumps({"splits": cal, "sequences_per_split": sequences,
                                                       "wall_seconds": round(wall, 1)}, indent=1))
    (args.out / f"{stem}.md").write_text(table + "\n")
    print(table)
    print(f"\n{len(jobs)} sequences ({len(results)} scene folders) in {wall:.0f} s -> {args.out}")
    return 0


def run_train(args: argparse.Namespace) -> int:
    from functools import partial

    from tqdm import tqdm

    from ggpt.synth.bench import make_train_sequence, train_jobs
    from ggpt.train.windows import cache_scene_xs, make_window, window_spec, write_plan

    try:
        k, m = (int(x) for x in args.shard.split("/"))
        assert 0 <= k < m
    except (ValueError, AssertionError):
        raise SystemExit(f"ggpt synth train: --shard {args.shard!r}: expected K/M with 0 <= K < M")
    if args.eval_scenes and args.xs_cache is None:
        raise SystemExit("ggpt synth train: --eval-scenes needs --xs-cache")
    if args.no_xs:
        items = [(i, str(p)) for i, p in train_jobs(args.out, args.num, k, m)]
        work = make_train_sequence
    else:
        specs = [window_spec(i, tuple(args.families), tuple(args.profiles), *args.views) for i in range(args.num)]
        write_plan(args.out, specs)
        items = [s for s in specs if s.index % m == k]
        work = partial(make_window, out=args.out)
    if args.workers <= 1:
        import torch

        torch.set_num_threads(1)
        for it in tqdm(items, desc=f"train shard {k}/{m}"):
            work(it)
        for root in tqdm(args.eval_scenes, desc="eval X_s"):
            cache_scene_xs(root, "vggt", args.xs_cache)
    else:
        import multiprocessing as mp

        from ggpt.synth.bench import _init_worker

        with mp.get_context("spawn").Pool(args.workers, initializer=_init_worker) as pool:
            for _ in tqdm(pool.imap_unordered(work, items), total=len(items), desc=f"train shard {k}/{m}"):
                pass
            for _ in pool.imap_unordered(partial(cache_scene_xs, profile="vggt", cache_root=args.xs_cache),
                                         args.eval_scenes):
                pass
            pool.close()
            pool.join()
    print(f"{len(items)} windows of shard {k}/{m} in {args.out}")
    return 0


def run_sample(args: argparse.Namespace) -> int:
    from ggpt.synth.sample import write_sample

    root = write_sample(args.out, args.views, SAMPLE_SEED)
    size = sum(p.stat().st_size for p in root.rglob("*") if p.is_file())
    print(f"sample scene ({args.views} indoor views) in {root}: {size / 1e6:.1f} MB")
    return 0


def run_gallery(args: argparse.Namespace) -> int:
    from ggpt.synth.gallery import gallery
    from ggpt.synth.generate import hash_seed, render_sequence

    rows = []
    for fam, index in GALLERY_SEQUENCES.items():
        root = None if args.bench is None else args.bench / f"{fam}-8" / f"{index:04d}"
        if root is not None and root.is_dir():
            from ggpt.io.scene import read_scene

            scene = read_scene(root)
            views, gt, prior = scene.views, scene.gt, scene.prior
        else:
            seq = render_sequence(fam, 8, hash_seed("bench", fam, 8, index), profiles=("vggt",))
            views, gt, prior = seq.scene.views, seq.scene.gt, seq.priors["vggt"]
        rows.append((f"{fam}-8 #{index}", views, gt, prior))
    if args.hololens is not None and args.hololens.exists():
        from ggpt.prior.simulated import simulate_prior
        from ggpt.synth.importer import load_window

        views, gt, filled = load_window(args.hololens, list(range(40, 56, 2)))
        rows.append(("hololens-000 (real, 8 views)", views, gt, simulate_prior(gt, views.images, "vggt", 0, fill=filled)))
    out = gallery(rows, args.out)
    print(f"gallery -> {out}")
    return 0


def run_import(args: argparse.Namespace) -> int:
    from ggpt.synth.importer import import_sequence

    for n in args.views:
        out = args.out / f"{args.source.name}-{n}"
        written = import_sequence(args.source, out, n, args.stride, args.windows, tuple(args.profiles))
        print(f"{len(written)} windows of {n} views -> {out}")
    return 0
