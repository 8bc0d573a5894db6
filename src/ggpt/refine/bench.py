"""``ggpt bench refine``: point AUC@5/10 cm of the prior, the classical baseline and GGPT, and GGPT's cost.

For each scene folder under ``--data`` (ground truth and ``prior.npz`` required) the sparse cloud X_s
comes from the SfM stage (``ggpt.matching.match_views`` then ``ggpt.sfm.pipeline.run_sfm``) when it
runs, otherwise from ``refine.synthetic_sfm`` (ground-truth points with noise; labelled
``xs_source: synthetic`` in the JSON). ``--xs`` forces one or the other.

Cost: one ``refine_ggpt`` call on the first ``--timing-views`` (8) views of the first scene with the
most views, in a fresh Python process,
so that its peak RSS (``resource.getrusage``) is GGPT's alone (it includes the interpreter and torch,
about 0.3-0.5 GB). Without ``--checkpoint`` an untrained ``tiny`` network is timed (its weights do
not change the cost).
"""

from __future__ import annotations

import argparse
import json
import logging
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict
from pathlib import Path

import torch

from ggpt.eval.metrics import evaluate_points
from ggpt.eval.table import markdown_table, write_json
from ggpt.io.scene import list_scene_dirs, read_scene
from ggpt.refine.api import refine
from ggpt.refine.ggpt_refiner import GGPTRefineConfig, refine_ggpt
from ggpt.refine.synthetic_sfm import SyntheticSfMConfig, synthetic_sfm
from ggpt.types import Scene, SfMResult

log = logging.getLogger(__name__)

COLUMNS = ["scene", "views", "xs_source", "num_xs", "linked_pct", "auc5_prior", "auc10_prior", "auc5_baseline",
           "auc10_baseline", "auc5_ggpt", "auc10_ggpt", "sfm_time_s", "baseline_time_s", "ggpt_scene_time_s"]


def list_scenes(data: str | Path, limit: int | None = None) -> list[Path]:
    """Scene folders under ``data`` (sorted) that hold images, ground truth and a prior."""
    roots = [p for p in list_scene_dirs(data) if (p / "prior.npz").is_file() and (p / "extrinsics.npy").is_file()]
    if not roots:
        raise FileNotFoundError(f"bench refine: no scene folders with prior.npz and extrinsics.npy under {data}")
    return roots[:limit] if limit else roots


def scene_sfm(scene: Scene, source: str = "auto") -> tuple[SfMResult, str]:
    """X_s for a scene and where it came from ("sfm" or "synthetic").

    Args:
        source: "sfm" (the SfM stage, errors propagate), "synthetic", or "auto" (SfM, synthetic if it fails).
    """
    if source not in ("auto", "sfm", "synthetic"):
        raise ValueError(f"bench refine: --xs must be auto, sfm or synthetic, got {source!r}")
    if source != "synthetic":
        try:
            from ggpt.matching import match_views
            from ggpt.sfm.pipeline import run_sfm

            return run_sfm(scene.views, scene.prior, match_views(scene.views, scene.prior)), "sfm"
        except Exception as exc:  # the SfM stage is another room's; any failure falls back, loudly
            if source == "sfm":
                raise
            log.warning("SfM stage failed on %s (%s: %s); using the synthetic X_s", scene.root, type(exc).__name__, exc)
    return synthetic_sfm(scene.gt, scene.prior, scene.views, SyntheticSfMConfig()), "synthetic"


def bench_scene(scene: Scene, sfm: SfMResult, source: str, checkpoint: str | None,
                ggpt_config: GGPTRefineConfig) -> dict:
    """AUC rows of one scene for every method that can run."""
    gt = scene.gt
    row = {"scene": Path(scene.root).name, "views": len(scene), "xs_source": source, "num_xs": sfm.points.shape[0],
           "linked_pct": float(sfm.guidance_mask.float().mean() * 100)}
    m = evaluate_points(scene.prior.points, gt)
    row.update(auc5_prior=m["auc5"], auc10_prior=m["auc10"])
    t = time.perf_counter()
    rec = refine(scene.prior, sfm, "baseline")
    row["baseline_time_s"] = time.perf_counter() - t
    m = evaluate_points(rec.points, gt)
    row.update(auc5_baseline=m["auc5"], auc10_baseline=m["auc10"])
    if checkpoint:
        t = time.perf_counter()
        rec = refine(scene.prior, sfm, "ggpt", checkpoint=checkpoint, config=ggpt_config)
        row["ggpt_scene_time_s"] = time.perf_counter() - t
        m = evaluate_points(rec.points, gt)
        row.update(auc5_ggpt=m["auc5"], auc10_ggpt=m["auc10"])
    return row


def first_views(scene: Scene, sfm: SfMResult, k: int) -> tuple[Scene, SfMResult]:
    """The scene and SfM result restricted to the first ``k`` views (X_s: points observed in them)."""
    if k >= len(scene):
        return scene, sfm
    idx = list(range(k))
    keep_obs = sfm.obs_view < k
    used = torch.zeros(sfm.points.shape[0], dtype=torch.bool)
    used[sfm.obs_point[keep_obs]] = True
    remap = torch.cumsum(used.long(), 0) - 1
    sub = SfMResult(sfm.cameras.subset(idx), sfm.points[used], sfm.colors[used], remap[sfm.obs_point[keep_obs]],
                    sfm.obs_view[keep_obs], sfm.obs_pixel[keep_obs], sfm.guidance[:k], sfm.guidance_mask[:k])
    return Scene(scene.views.subset(idx), scene.gt.subset(idx) if scene.gt else None, scene.prior.subset(idx),
                 scene.root), sub


def _timing_main(payload: str) -> None:
    """Entry of the timing process: one ``refine_ggpt`` call; prints time and peak RSS as JSON."""
    import resource

    from ggpt.refine.patches import PatchConfig

    data = torch.load(payload, weights_only=False)
    if data["checkpoint"]:
        from ggpt.model.checkpoint import load_checkpoint

        net = load_checkpoint(data["checkpoint"])
    else:
        from ggpt.model.ggpt_net import GGPTNet

        net = GGPTNet(data["model"]).eval()
    config = data["config"]
    cfg = GGPTRefineConfig(**{**config, "patches": PatchConfig(**config["patches"])})
    seen = {"chunks": 0, "points": 0}

    def counted(coords, is_guidance, link, has_link, offsets):
        seen["chunks"] += offsets.numel()
        seen["points"] += coords.shape[0]
        return net(coords, is_guidance, link, has_link, offsets)

    before = resource.getrusage(resource.RUSAGE_SELF)
    t = time.perf_counter()
    refine_ggpt(data["prior"], data["sfm"], counted, cfg)
    elapsed = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_SELF)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    print(json.dumps({"ggpt_time_s": elapsed, "ggpt_cpu_s": cpu, "ggpt_peak_mem_gb": after.ru_maxrss / 1e6,
                      "ggpt_chunks": seen["chunks"], "ggpt_network_points": seen["points"],
                      "torch_threads": torch.get_num_threads()}))


def time_ggpt(scene: Scene, sfm: SfMResult, checkpoint: str | None, model: str = "tiny",
              config: GGPTRefineConfig = GGPTRefineConfig()) -> dict:
    """Wall time and peak RSS (GB) of one ``refine_ggpt`` call, in a fresh Python process."""
    with tempfile.TemporaryDirectory() as tmp:
        payload = str(Path(tmp) / "scene.pt")
        torch.save({"prior": scene.prior, "sfm": sfm, "checkpoint": checkpoint, "model": model,
                    "config": asdict(config)}, payload)
        code = "import sys; from ggpt.refine.bench import _timing_main; _timing_main(sys.argv[1])"
        proc = subprocess.run([sys.executable, "-c", code, payload], capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"bench refine: the GGPT timing process failed ({proc.returncode}): {proc.stderr[-2000:]}")
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    out.update(timing_scene=Path(scene.root).name, timing_views=len(scene),
               timing_model=checkpoint or f"{model} (untrained)", dense_stride=config.dense_stride,
               max_guidance=config.max_guidance)
    return out


def run(args: argparse.Namespace) -> int:
    cfg = GGPTRefineConfig(dense_stride=args.dense_stride, max_guidance=args.max_guidance or None)
    rows, timing_case = [], None
    for root in list_scenes(args.data, args.limit):
        scene = read_scene(root)
        if scene.gt is None or scene.prior is None:
            log.warning("skipping %s: needs ground truth and prior.npz", root)
            continue
        t = time.perf_counter()
        sfm, source = scene_sfm(scene, args.xs)
        sfm_time = time.perf_counter() - t
        row = bench_scene(scene, sfm, source, args.checkpoint, cfg)
        row["sfm_time_s"] = sfm_time
        rows.append(row)
        log.info("%s", {k: row.get(k) for k in COLUMNS if k in row})
        if timing_case is None or len(scene) > len(timing_case[0]):
            timing_case = (scene, sfm)
    if not rows:
        raise FileNotFoundError(f"bench refine: no usable scenes under {args.data}")
    keys = [k for k in COLUMNS if k.startswith("auc") or k.endswith("time_s")]
    mean = {k: sum(r[k] for r in rows) / len(rows) for k in keys if all(k in r for r in rows)}
    sources = sorted({r["xs_source"] for r in rows})
    result = {"bench": "refine", "data": str(args.data), "xs_source": sources[0] if len(sources) == 1 else "mixed",
              "num_scenes": len(rows), **mean, "scenes": rows}
    if not args.no_timing:
        result.update(time_ggpt(*first_views(*timing_case, args.timing_views), args.checkpoint, args.timing_model, cfg))
    write_json(args.json, result)
    table_rows = rows + [{"scene": "mean", **mean}]
    print(markdown_table(table_rows, [c for c in COLUMNS if any(c in r for r in table_rows)]))
    if not args.no_timing:
        print(f"\nGGPT cost on {result['timing_scene']} ({result['timing_views']} views, {result['timing_model']}, "
              f"dense stride {result['dense_stride']}, max guidance {result['max_guidance']}): "
              f"{result['ggpt_time_s']:.1f} s wall, {result['ggpt_cpu_s']:.1f} s CPU, {result['ggpt_chunks']} chunks, "
              f"{result['ggpt_network_points']} points through the network, peak RSS {result['ggpt_peak_mem_gb']:.2f} GB")
    return 0


def register_bench(sub) -> None:
    p = sub.add_parser("refine", help="point AUC of prior / classical baseline / GGPT refinement, GGPT time and memory")
    p.add_argument("--data", required=True, help="folder of scene folders (images, GT, prior.npz)")
    p.add_argument("--json", required=True, help="where to write the results")
    p.add_argument("--checkpoint", default=None, help="GGPT checkpoint folder; without it GGPT accuracy is not run")
    p.add_argument("--limit", type=int, default=None, help="at most this many scenes")
    p.add_argument("--xs", default="auto", choices=["auto", "sfm", "synthetic"],
                   help="X_s from the SfM stage, the synthetic stand-in, or SfM with synthetic fallback")
    p.add_argument("--dense-stride", type=int, default=6,
                   help="GGPT: every s-th pixel in x and y through the network (1 = all, the paper)")
    p.add_argument("--max-guidance", type=int, default=30_000,
                   help="GGPT: at most this many X_s points through the network (0 = all, the paper)")
    p.add_argument("--timing-model", default="tiny", help="untrained GGPTNet config timed without --checkpoint")
    p.add_argument("--timing-views", type=int, default=8, help="views of the timed scene (its first K)")
    p.add_argument("--no-timing", action="store_true", help="skip the GGPT time / memory measurement")
    p.set_defaults(func=run)
