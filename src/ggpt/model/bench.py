"""``ggpt bench network``: training cost per point of the GGPT network, old vs new code, 1 vs 2 threads.

Each measurement runs in a fresh process (``bench_worker.py``) that imports ``ggpt`` either from
this checkout ("new") or from an export of an older commit (``git archive --old-rev``, default the
commit before the lean network, "old"), so the old implementation runs through its own code. Per
setting it reports:

- time: forward + loss + backward of one batch, median over ``--repeats`` steps after one untimed
  step, as ms per point (wall and CPU), with ``os.getloadavg()`` before and after;
- memory: peak RSS growth during the first full-size step over the RSS just before it, per point,
  in KB (1000 bytes), with glibc's default malloc (what a training process sees; it keeps freed
  blocks, so this is above the live tensors) and, once per implementation, with
  ``MALLOC_MMAP_THRESHOLD_=131072`` (every large tensor is mapped and unmapped, so RSS follows
  the live tensors; slower, so not timed).

Old and new runs are interleaved (round r: old 1 thread, new 1 thread, old 2, new 2, ...) because
the machine is shared. The input is one chunk: with ``--scene``, a training chunk of that scene (the
synthetic X_s of ``refine.synthetic_sfm``, ``make_training_sample``) subsampled at random to
``--points``; without it, points on a wavy sheet. ``--inference`` adds full-density inference:
``refine_ggpt`` with every pixel of the scene's views (``dense_stride=1``) and all of X_s, with an
untrained ``tiny`` network (weights do not change the cost).
"""

from __future__ import annotations

import json
import logging
import os
import statistics
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

import torch

from ggpt.eval.table import markdown_table, write_json
from ggpt.runtime import available_cores, configure_threads
from ggpt.types import ValidationError

log = logging.getLogger(__name__)

OLD_REV = "6a2c012"  # the last commit before the lean network (issue 10)
WORKER = Path(__file__).with_name("bench_worker.py")
REPO = Path(__file__).resolve().parents[3]
LIVE_MALLOC = {"MALLOC_MMAP_THRESHOLD_": "131072"}


def sheet_input(num_points: int, seed: int = 0) -> dict[str, torch.Tensor]:
    """One chunk on a wavy sheet: 80 % dense points (half linked to a guidance point), 20 % guidance.

    Returns:
        coords, link, target (P, 3); is_guidance, has_link, valid (P,) bool; offsets (1,).
    """
    g = torch.Generator().manual_seed(seed)
    uv = torch.rand(num_points, 2, generator=g) * 0.8 + 0.1
    gt = torch.cat([uv, 0.5 + 0.1 * torch.sin(5 * uv[:, :1]) * torch.cos(4 * uv[:, 1:])], dim=1)
    n_guide = num_points // 5
    is_guidance = torch.arange(num_points) >= num_points - n_guide
    coords = gt + 0.01 * torch.randn(num_points, 3, generator=g) * ~is_guidance[:, None]
    has_link = ~is_guidance & (torch.rand(num_points, generator=g) < 0.5)
    link = torch.where(has_link[:, None], gt, 0.0)
    return {"coords": coords, "is_guidance": is_guidance, "link": link, "has_link": has_link, "target": gt,
            "valid": ~is_guidance, "offsets": torch.tensor([num_points])}


def scene_input(scene_dir: str | Path, num_points: int, seed: int = 0) -> dict[str, torch.Tensor]:
    """A training chunk of a scene (synthetic X_s), ``num_points`` of its points drawn at random."""
    from ggpt.refine.ggpt_refiner import make_training_sample

    scene, sfm = _scene_and_sfm(scene_dir)
    g = torch.Generator().manual_seed(seed)
    sample = make_training_sample(scene.prior, sfm, scene.gt.points(), scene.gt.valid, g)
    if sample is None or sample.coords.shape[0] < num_points:
        got = 0 if sample is None else sample.coords.shape[0]
        raise ValidationError(f"bench network: {scene_dir} gave a training chunk of {got} points, "
                              f"expected at least --points {num_points}")
    pick = torch.randperm(sample.coords.shape[0], generator=g)[:num_points]
    return {"coords": sample.coords[pick], "is_guidance": sample.is_guidance[pick], "link": sample.link[pick],
            "has_link": sample.has_link[pick], "target": sample.target[pick], "valid": sample.valid[pick],
            "offsets": torch.tensor([num_points])}


def _scene_and_sfm(scene_dir: str | Path):
    from ggpt.io.scene import read_scene
    from ggpt.refine.synthetic_sfm import synthetic_sfm

    root = Path(scene_dir)
    if not (root / "prior.npz").is_file() or not (root / "extrinsics.npy").is_file():
        raise ValidationError(f"bench network: {root} is not a scene folder with prior.npz and ground truth")
    scene = read_scene(root)
    return scene, synthetic_sfm(scene.gt, scene.prior, scene.views)


def export_rev(rev: str, dest: Path) -> Path | None:
    """``src/`` of commit ``rev`` of this checkout, written under ``dest``; None where git cannot."""
    archive = dest / "old.tar"
    try:
        with open(archive, "wb") as f:
            subprocess.run(["git", "-C", str(REPO), "archive", rev, "src/ggpt"], stdout=f, check=True,
                           stderr=subprocess.PIPE)
    except (OSError, subprocess.CalledProcessError) as exc:
        log.warning("bench network: cannot export %s from %s (%s); old implementation n/a", rev, REPO, exc)
        return None
    with tarfile.open(archive) as tar:
        tar.extractall(dest / "old", filter="data")
    return dest / "old" / "src"


def run_worker(spec: dict, workdir: Path, env_extra: dict[str, str] | None = None) -> dict:
    """One measurement in a fresh process; returns the worker's JSON result."""
    path = workdir / "spec.json"
    path.write_text(json.dumps(spec))
    env = {**os.environ, "OMP_NUM_THREADS": str(spec["threads"]), **(env_extra or {})}
    proc = subprocess.run([sys.executable, "-P", str(WORKER), str(path)], capture_output=True, text=True, env=env)
    if proc.returncode != 0:
        raise RuntimeError(f"bench network worker failed ({spec['mode']}, {spec['src']}):\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _row(impl: str, config: str, threads: int, n: int, res: dict, rnd: int | None) -> dict:
    timed = bool(res["times_s"])
    wall = statistics.median(res["times_s"]) / n * 1e3 if timed else None
    cpu = statistics.median(res["cpu_s"]) / n * 1e3 if timed else None
    return {"impl": impl, "config": config, "threads": threads, "round": rnd, "points": n,
            "ms_per_point": wall, "cpu_ms_per_point": cpu,
            "kb_per_point": res["peak_growth_bytes"] / n / 1e3, "load_before": res["load_before"],
            "load_after": res["load_after"]}


def summarize(rows: list[dict]) -> list[dict]:
    """Median ms and KB per point per (config, impl, threads), with old / new ratios where both exist."""
    out = []
    keys = sorted({(r["config"], r["threads"], r["impl"]) for r in rows if r["round"] is not None})
    for config, threads, impl in keys:
        sel = [r for r in rows if (r["config"], r["threads"], r["impl"]) == (config, threads, impl)
               and r["round"] is not None]
        live = [r for r in rows if (r["config"], r["impl"]) == (config, impl) and r["round"] is None]
        out.append({"config": config, "impl": impl, "threads": threads, "runs": len(sel),
                    "ms_per_point": statistics.median(r["ms_per_point"] for r in sel),
                    "cpu_ms_per_point": statistics.median(r["cpu_ms_per_point"] for r in sel),
                    "kb_per_point": statistics.median(r["kb_per_point"] for r in sel),
                    "kb_per_point_live": live[0]["kb_per_point"] if live else None,
                    "load": statistics.median(r["load_before"] for r in sel)})
    for s in out:
        old = [o for o in out if o["impl"] == "old" and (o["config"], o["threads"]) == (s["config"], s["threads"])]
        if s["impl"] == "new" and old:
            s["speedup_vs_old"] = old[0]["ms_per_point"] / s["ms_per_point"]
            s["cpu_speedup_vs_old"] = old[0]["cpu_ms_per_point"] / s["cpu_ms_per_point"]
            s["memory_ratio_vs_old"] = old[0]["kb_per_point"] / s["kb_per_point"]
    return out


def run(args) -> int:
    configure_threads(1)  # the parent only prepares inputs; the workers set their own threads
    threads = sorted(set(args.threads))
    if max(threads) > available_cores():
        log.warning("bench network: --threads %s exceeds the %d cores here", threads, available_cores())
    with tempfile.TemporaryDirectory(prefix="ggpt-bench-network-") as tmp:
        work = Path(tmp)
        inp = scene_input(args.scene, args.points) if args.scene else sheet_input(args.points)
        torch.save(inp, work / "input.pt")
        srcs = {"new": str(Path(__file__).resolve().parents[2])}
        old = None if args.no_old else export_rev(args.old_rev, work)
        if old is not None:
            srcs = {"old": str(old), **srcs}
        rows = []
        for config in args.configs:
            for rnd in range(args.rounds):
                for th in threads:
                    for impl, src in srcs.items():
                        spec = {"src": src, "threads": th, "config": config, "mode": "train",
                                "input": str(work / "input.pt"), "repeats": args.repeats}
                        rows.append(_row(impl, config, th, args.points, run_worker(spec, work), rnd))
                        log.info("network %s", rows[-1])
            for impl, src in srcs.items():
                spec = {"src": src, "threads": 1, "config": config, "mode": "train",
                        "input": str(work / "input.pt"), "repeats": 0}
                res = run_worker(spec, work, LIVE_MALLOC)
                rows.append(_row(impl, config, 1, args.points, res, None))
        inference = []
        if args.inference:
            if not args.scene:
                raise ValidationError("bench network: --inference needs --scene (a scene folder with prior.npz)")
            scene, sfm = _scene_and_sfm(args.scene)
            torch.save({"prior": scene.prior, "sfm": sfm}, work / "scene.pt")
            for th in threads:
                for impl in args.inference_impl:
                    if impl not in srcs:
                        continue
                    spec = {"src": srcs[impl], "threads": th, "config": "tiny", "mode": "refine",
                            "input": str(work / "scene.pt")}
                    res = run_worker(spec, work)
                    inference.append({"impl": impl, "threads": th, "views": scene.prior.points.shape[0],
                                      "dense_points": int(scene.prior.points[..., 0].numel()),
                                      "guidance_points": int(sfm.points.shape[0]),
                                      "time_s": res["times_s"][0], "cpu_s": res["cpu_s"][0],
                                      "peak_growth_gb": res["peak_growth_bytes"] / 1e9,
                                      "load_before": res["load_before"], "load_after": res["load_after"]})
                    log.info("inference %s", inference[-1])
    summary = summarize(rows)
    result = {"bench": "network", "points": args.points, "input": str(args.scene) if args.scene else "sheet",
              "old_rev": args.old_rev if old is not None else None, "cores": available_cores(),
              "memory": "peak RSS growth of a fresh process during its first step (glibc default malloc); "
                        "kb_per_point_live with MALLOC_MMAP_THRESHOLD_=131072",
              "summary": summary, "runs": rows, "inference": inference}
    if args.json:
        write_json(args.json, result)
    cols = ["config", "impl", "threads", "runs", "ms_per_point", "cpu_ms_per_point", "kb_per_point",
            "kb_per_point_live", "load", "speedup_vs_old", "cpu_speedup_vs_old", "memory_ratio_vs_old"]
    print(markdown_table(summary, [c for c in cols if any(c in s for s in summary)]))
    if inference:
        print()
        print(markdown_table(inference, list(inference[0])))
    return 0


def register_bench(sub) -> None:
    """``ggpt bench network [--points N] [--threads 1 2] [--json F] ...``."""
    p = sub.add_parser("network", help="GGPT network training time and memory per point, old vs new, 1 vs 2 threads")
    p.add_argument("--points", type=int, default=25_000, help="points in the one training chunk")
    p.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="torch thread counts to measure")
    p.add_argument("--configs", nargs="+", default=["tiny"], help="GGPTNet configs (tiny, base)")
    p.add_argument("--rounds", type=int, default=2, help="interleaved rounds of every setting")
    p.add_argument("--repeats", type=int, default=2, help="timed steps per run (after one untimed step)")
    p.add_argument("--scene", default=None, help="scene folder for a real training chunk (else a wavy sheet)")
    p.add_argument("--old-rev", default=OLD_REV, help="commit whose src/ggpt is the old implementation")
    p.add_argument("--no-old", action="store_true", help="measure this checkout only")
    p.add_argument("--inference", action="store_true",
                   help="also time full-density refine_ggpt (every pixel, all of X_s) on --scene")
    p.add_argument("--inference-impl", nargs="+", default=["new"], choices=["old", "new"],
                   help="implementations timed for --inference")
    p.add_argument("--json", default=None, help="write the results here")
    p.set_defaults(func=run)
