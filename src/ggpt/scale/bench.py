"""``ggpt bench scale``: time and peak memory of the whole chain against the number of views.

For each family, the longest sequence under ``--data`` (``<family>-<N>/0000`` with the largest N,
as ``ggpt synth benchmark --split long`` writes it) is cut to its first n views for every requested
n <= N. Each cut runs in a fresh Python process (so its peak memory is its own), through the chain
a user runs: reading the n-view scene (``io.scene.read_scene``, images, prior and ground truth at
the working width), grounding (``pipeline.ground``: dense matching, BA, DLT, guidance, all rounds),
refinement (``refine.api.refine``, the pipeline's default refiner unless ``--refine``) and the
outputs (``pipeline.write_outputs`` into a temporary folder). The n-view scene is a folder of
links to the first n images and depth maps with the cameras and the prior cut to n views, written
before the process starts, so reading it costs what reading an n-view scene costs.

Memory (``scale.memory``): before each stage freed heap pages go back to the kernel
(``malloc_trim``) and the process's peak RSS (``VmHWM``) is reset (``/proc/self/clear_refs``); the
stage's peak is ``VmHWM`` at its end, so ``peak_mem_<stage>_gb`` is the most the process held
during the stage (what earlier stages still hold included: the views and the prior stay alive),
and ``peak_mem_gb`` the largest over the run. Accuracy is scored after the timed chain, as
``ggpt bench sfm`` (pose AUC@5 over all view pairs, ``eval.metrics.pose_auc``) and ``ggpt bench
refine`` (point AUC@5 cm after a robust Sim3 to the ground truth, ``eval.metrics.evaluate_points``)
score it.

A run that fails (an exception, ``MemoryError``, a crash, the ``--timeout``) is a row with its
``error`` and None (n/a) for everything it did not measure; the JSON is written after every run.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import re
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ggpt.eval.table import markdown_table, write_json

log = logging.getLogger(__name__)

STAGES = ("prior", "grounding", "refine", "outputs")
TIME_KEYS = ("time_prior_s", "time_matching_s", "time_sfm_s", "time_ba_s", "time_dlt_s", "time_guidance_s",
             "time_refine_s", "time_outputs_s", "time_total_s")
MEM_KEYS = ("peak_mem_gb",) + tuple(f"peak_mem_{s}_gb" for s in STAGES)
SCORE_KEYS = ("pose_auc5_prior", "pose_auc5_ba", "auc5_prior", "auc5_refined")
# the largest camera-centre error after a similarity of the centres, in metres (n/a under 3 views): pose
# AUC@5 reads angles only, and a walk's cameras can bend by centimetres at the same AUC (docs/many-views.md)
CENTRE_KEYS = ("centre_err_prior_m", "centre_err_ba_m")
ROW_KEYS = ("family", "views", "pairs", "all_pairs", *TIME_KEYS, *MEM_KEYS, *SCORE_KEYS, *CENTRE_KEYS, "grounding_rounds",
            "ba_decision", "refine", "error")
TABLE_COLUMNS = ["family", "views", "all_pairs", "pairs", "time_prior_s", "time_matching_s", "time_sfm_s",
                 "time_refine_s", "time_outputs_s", "time_total_s", "peak_mem_gb", "pose_auc5_ba", "centre_err_ba_m", "auc5_refined",
                 "ba_decision", "error"]
FIT_FROM_VIEWS = 16  # the scaling exponent is fitted on runs with at least this many views


@dataclass
class Sequence:
    """The longest sequence of one family: its scene folder and number of views."""

    family: str
    root: Path
    views: int


def longest_sequences(data: str | Path, families: list[str]) -> dict[str, Sequence]:
    """Per family, ``<family>-<N>/0000`` with the largest N under ``data`` (families without one are absent)."""
    data = Path(data)
    if not data.is_dir():
        raise FileNotFoundError(f"bench scale: --data {data} is not a folder")
    found: dict[str, Sequence] = {}
    for d in sorted(data.iterdir()):
        m = re.fullmatch(r"(.+)-(\d+)", d.name)
        if not m or m.group(1) not in families or not (d / "0000" / "images").is_dir():
            continue
        n = int(m.group(2))
        if m.group(1) not in found or n > found[m.group(1)].views:
            found[m.group(1)] = Sequence(m.group(1), d / "0000", n)
    return found


def cut_scene(root: Path, n: int, out: Path) -> Path:
    """A scene folder at ``out`` holding the first ``n`` views of ``root``: links to its images and
    depth maps, its cameras and its prior cut to n (every prior array whose first axis is N)."""
    from ggpt.io.images import list_images

    images = list_images(root / "images")
    if n > len(images):
        raise ValueError(f"bench scale: {root} has {len(images)} views, fewer than {n}")
    (out / "images").mkdir(parents=True)
    for p in images[:n]:
        (out / "images" / p.name).symlink_to(p.resolve())
        depth = root / "depths" / f"{p.stem}.npy"
        if depth.is_file():
            (out / "depths").mkdir(exist_ok=True)
            (out / "depths" / depth.name).symlink_to(depth.resolve())
    for name in ("extrinsics.npy", "intrinsics.npy"):
        if (root / name).is_file():
            a = np.load(root / name)
            np.save(out / name, a[:n] if a.ndim == 3 and a.shape[0] == len(images) else a)
    if (root / "prior.npz").is_file():
        with np.load(root / "prior.npz") as z:
            np.savez(out / "prior.npz", **{k: z[k][:n] if z[k].ndim and z[k].shape[0] == len(images) else z[k]
                                           for k in z.files})
    return out


def _emit(row: dict) -> None:
    print("SCALE_ROW " + json.dumps(row, default=float), flush=True)


def _worker(spec_json: str) -> None:
    """One run of the chain in this process (the fresh process of ``run_one``); prints its row after
    every stage so that a crash keeps what was measured."""
    import torch

    spec = json.loads(spec_json)
    if spec.get("threads"):
        torch.set_num_threads(spec["threads"])
    from ggpt.eval.metrics import evaluate_points, pose_auc
    from ggpt.io.scene import read_scene
    from ggpt.matching import MatchConfig
    from ggpt.pipeline import PipelineResult, ground, write_outputs
    from ggpt.refine.api import refine
    from ggpt.scale.memory import StageMeter
    from ggpt.sfm import SfMConfig
    from ggpt.sfm.bench import camera_errors

    meter = StageMeter()
    row: dict = {}

    def publish() -> None:
        row.update({f"time_{s}_s": meter.times[s] for s in ("prior", "refine", "outputs") if s in meter.times})
        row.update({f"peak_mem_{s}_gb": v for s, v in meter.peaks.items()})
        row["peak_mem_gb"] = meter.whole_peak_gb()
        _emit(row)

    with meter.stage("prior"):
        scene = read_scene(spec["scene"], target_width=spec["width"])
        if scene.prior is None:
            raise FileNotFoundError(f"bench scale: {spec['scene']} has no prior.npz")
    publish()
    views, prior = scene.views, scene.prior
    match = MatchConfig(pairs="all" if spec["all_pairs"] else "auto")
    if spec.get("partners"):
        match.partners = spec["partners"]
    if spec.get("pair_rank"):
        match.pair_rank = spec["pair_rank"]
    if spec.get("pair_degree"):
        match.pair_degree = spec["pair_degree"]
    with meter.stage("grounding"):
        g = ground(views, prior, match, SfMConfig())
        sfm = g.sfm
        del g.matches
    row.update(pairs=int(g.timings["matched_pairs"]), time_matching_s=g.timings["time_matching_s"],
               time_sfm_s=g.timings["time_matching_s"] + g.timings["time_sfm_s"],
               time_ba_s=sfm.timings.get("time_ba_s"), time_dlt_s=sfm.timings.get("time_dlt_s"),
               time_guidance_s=sfm.timings.get("time_guidance_s"), grounding_rounds=g.timings["grounding_rounds"],
               ba_decision=sfm.ba_report.get("ba_decision"), ba_reason=sfm.ba_report.get("ba_reason"),
               ba_held_back_views=sfm.ba_report.get("ba_held_back_views"),
               time_anchors_s=sfm.timings.get("time_anchors_s"))
    publish()
    with meter.stage("refine"):
        rec = refine(prior, sfm, method=spec["refine"], checkpoint=spec.get("checkpoint"), colors=views.images)
    publish()
    with meter.stage("outputs"), tempfile.TemporaryDirectory() as out:
        write_outputs(PipelineResult(prior, sfm, rec, dict(g.timings)), views, out)
    row["time_total_s"] = sum(meter.times[s] for s in STAGES)
    publish()
    if scene.gt is not None:
        row["pose_auc5_prior"] = pose_auc(prior.cameras, scene.gt.cameras, (5,))["pose_auc5"]
        row["pose_auc5_ba"] = pose_auc(sfm.cameras, scene.gt.cameras, (5,))["pose_auc5"]
        for key, cams in (("centre_err_prior_m", prior.cameras), ("centre_err_ba_m", sfm.cameras)):
            centre = camera_errors(cams, scene.gt.cameras)["centre"]
            row[key] = centre if math.isfinite(centre) else None
        if bool(scene.gt.valid.any()):
            row["auc5_prior"] = evaluate_points(prior.points, scene.gt)["auc5"]
            row["auc5_refined"] = evaluate_points(rec.points, scene.gt)["auc5"]
    publish()


def empty_row(family: str, views: int, all_pairs: bool, refine: str) -> dict:
    """A row with every measurement n/a (None)."""
    row = {k: None for k in ROW_KEYS}
    row.update(family=family, views=views, all_pairs=all_pairs, refine=refine)
    return row


def run_one(seq: Sequence, n: int, all_pairs: bool, args: argparse.Namespace) -> dict:
    """The row of one run (a fresh process on the first ``n`` views of ``seq``)."""
    row = empty_row(seq.family, n, all_pairs, args.refine)
    with tempfile.TemporaryDirectory() as tmp:
        scene = cut_scene(seq.root, n, Path(tmp) / f"{seq.family}-{n}")
        spec = {"scene": str(scene), "width": args.width, "all_pairs": all_pairs, "partners": args.partners,
                "pair_rank": args.pair_rank, "pair_degree": args.pair_degree, "refine": args.refine,
                "checkpoint": args.checkpoint, "threads": args.threads}
        code = "import sys; from ggpt.scale.bench import _worker; _worker(sys.argv[1])"
        try:
            proc = subprocess.run([sys.executable, "-c", code, json.dumps(spec)], capture_output=True, text=True,
                                  timeout=args.timeout, check=False)
            stdout, stderr, rc = proc.stdout, proc.stderr, proc.returncode
        except subprocess.TimeoutExpired as exc:
            stdout = exc.stdout.decode() if isinstance(exc.stdout, bytes) else (exc.stdout or "")
            stderr, rc = f"timeout after {args.timeout:g} s", None
    rows = [json.loads(line[len("SCALE_ROW "):]) for line in stdout.splitlines() if line.startswith("SCALE_ROW ")]
    if rows:
        row.update(rows[-1])
    if rc != 0:
        row["error"] = _error_line(stderr, rc)
    return row


def _error_line(stderr: str, rc: int | None) -> str:
    """The last line of a traceback (e.g. ``MemoryError``) or the exit status (a kill has no traceback)."""
    lines = [ln for ln in stderr.strip().splitlines() if ln.strip()]
    last = lines[-1].strip() if lines else ""
    if rc is None:
        return stderr
    if rc < 0:
        return f"killed by signal {-rc} (out of memory?)" + (f": {last}" if last else "")
    return last or f"exit status {rc}"


def fit_exponent(views: list[int], times: list[float | None], min_views: int = FIT_FROM_VIEWS) -> float | None:
    """Slope of log(time) against log(views) over runs with at least ``min_views`` views (least squares);
    None with fewer than two distinct view counts."""
    pts = [(math.log(v), math.log(t)) for v, t in zip(views, times)
           if v >= min_views and isinstance(t, (int, float)) and t > 0]
    if len({x for x, _ in pts}) < 2:
        return None
    x, y = np.array(pts).T
    return float(np.polyfit(x, y, 1)[0])


def summarize(rows: list[dict]) -> dict:
    """Per family and pair mode: the exponent of ``time_total_s`` (and of ``peak_mem_gb``) against views
    fitted log-log from 16 views on, seconds per view of every run, and the largest peak memory."""
    out: dict = {}
    for fam in sorted({r["family"] for r in rows}):
        for exhaustive in (False, True):
            rs = sorted((r for r in rows if r["family"] == fam and r["all_pairs"] == exhaustive and not r["error"]),
                        key=lambda r: r["views"])
            if not rs and exhaustive:
                continue
            v = [r["views"] for r in rs]
            mem = [r["peak_mem_gb"] for r in rs if r["peak_mem_gb"] is not None]
            out[fam + (" all pairs" if exhaustive else "")] = {
                "time_exponent": fit_exponent(v, [r["time_total_s"] for r in rs]),
                "mem_exponent": fit_exponent(v, [r["peak_mem_gb"] for r in rs]),
                "fit_from_views": FIT_FROM_VIEWS,
                "seconds_per_view": {str(r["views"]): r["time_total_s"] / r["views"] for r in rs
                                     if r["time_total_s"] is not None},
                "max_peak_mem_gb": max(mem) if mem else None,
                "failed_runs": sum(1 for r in rows if r["family"] == fam and r["all_pairs"] == exhaustive
                                   and r["error"]),
            }
    return out


def run(args: argparse.Namespace) -> int:
    """``ggpt bench scale``."""
    seqs = longest_sequences(args.data, args.families)
    if not seqs:
        raise FileNotFoundError(f"bench scale: no <family>-<N>/0000 scene folders for {args.families} under "
                                f"{args.data} (write them with `ggpt synth benchmark --split long --out DIR`)")
    from ggpt.refine.api import GGPT_INPUTS

    if args.refine in GGPT_INPUTS and not args.checkpoint:
        from ggpt.weights import shipped_checkpoint_for

        ck = shipped_checkpoint_for(GGPT_INPUTS[args.refine])
        args.checkpoint = str(ck) if ck else None
    rows: list[dict] = []
    result = {"bench": "scale", "data": str(args.data), "width": args.width, "refine": args.refine, "runs": rows,
              "summary": {}}
    for fam in args.families:
        if fam not in seqs:
            log.warning("bench scale: no %s-<N>/0000 under %s; family skipped", fam, args.data)
            continue
        seq = seqs[fam]
        for n in sorted(set(args.views)):
            if n > seq.views:
                log.info("bench scale: %s has %d views; %d skipped", seq.root, seq.views, n)
                continue
            for exhaustive in ((False, True) if args.all_pairs and n <= args.all_pairs_up_to else (False,)):
                t0 = time.perf_counter()
                row = run_one(seq, n, exhaustive, args)
                rows.append(row)
                result["summary"] = summarize(rows)
                write_json(args.json, result)
                log.info("bench scale: %s %d views%s: %s (%.0f s)", fam, n, " (all pairs)" if exhaustive else "",
                         row["error"] or f"total {row['time_total_s']:.1f} s, peak {row['peak_mem_gb']} GB",
                         time.perf_counter() - t0)
    if args.plot:
        from ggpt.scale.plot import plot_scaling

        plot_scaling(rows, args.plot, f"ggpt bench scale --data {args.data} (width {args.width}, refine {args.refine})")
    print(markdown_table(rows, TABLE_COLUMNS))
    summary_rows = [{"family": k, **{kk: vv for kk, vv in v.items() if kk != "seconds_per_view"},
                     "seconds_per_view": ", ".join(f"{n}: {s:.2f}" for n, s in v["seconds_per_view"].items())}
                    for k, v in result["summary"].items()]
    if summary_rows:
        print()
        print(markdown_table(summary_rows))
    return 0


def register_bench(sub) -> None:
    from ggpt.pipeline import PipelineConfig
    from ggpt.refine.api import METHODS

    p = sub.add_parser("scale", help="time and peak memory of every stage against the number of views")
    p.add_argument("--data", required=True, help="folder with <family>-<N>/0000 sequences (ggpt synth benchmark "
                                                 "--split long)")
    p.add_argument("--json", required=True, help="where to write the runs and the summary")
    p.add_argument("--views", type=int, nargs="+", default=[8, 16, 32, 50, 100], help="view counts to run")
    p.add_argument("--families", nargs="+", default=["indoor", "outdoor"])
    p.add_argument("--all-pairs", action="store_true", help="also run with every pair matched (the exhaustive rows)")
    p.add_argument("--all-pairs-up-to", type=int, default=32,
                   help="exhaustive rows only up to this many views (50 views are 2450 pairs; default 32)")
    p.add_argument("--partners", type=int, default=0, help="k of pair selection (0: MatchConfig's default)")
    p.add_argument("--pair-rank", choices=["coverage", "overlap"], default=None,
                   help="how partners are ranked (default: MatchConfig's; ggpt.matching.pairs)")
    p.add_argument("--pair-degree", choices=["union", "bounded"], default=None,
                   help="how the views' partners combine (default: MatchConfig's; ggpt.matching.pairs)")
    p.add_argument("--refine", default=PipelineConfig().refine, choices=METHODS, help="refiner (default: the pipeline's)")
    p.add_argument("--checkpoint", default=None, help="GGPT weights for --refine ggpt / ggpt_baseline (default: the shipped ones)")
    p.add_argument("--width", type=int, default=518, help="working width")
    p.add_argument("--threads", type=int, default=0, help="torch threads per run (0: torch's default)")
    p.add_argument("--timeout", type=float, default=3600.0, help="seconds a run may take before it is recorded as failed")
    p.add_argument("--plot", default=None, help="write the time / memory plot here (e.g. docs/scaling.png)")
    p.set_defaults(func=run)
