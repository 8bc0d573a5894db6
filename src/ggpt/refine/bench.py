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
from dataclasses import asdict, replace
from pathlib import Path

import torch
from torch import Tensor

from ggpt.eval.metrics import evaluate_points
from ggpt.eval.table import markdown_table, write_json
from ggpt.io.scene import list_scene_dirs, read_scene
from ggpt.refine.api import refine
from ggpt.refine.baseline import BaselineConfig
from ggpt.refine.ggpt_refiner import GGPT_METHODS, GGPTRefineConfig, refine_ggpt
from ggpt.refine.synthetic_sfm import SyntheticSfMConfig, synthetic_sfm
from ggpt.types import Scene, SfMResult

log = logging.getLogger(__name__)

COLUMNS = ["scene", "views", "xs_source", "num_xs", "linked_pct", "auc5_prior", "auc10_prior", "auc5_baseline",
           "auc10_baseline", "auc5_ggpt", "auc10_ggpt", "auc5_ggpt_baseline", "auc10_ggpt_baseline", "sfm_time_s",
           "baseline_time_s", "ggpt_scene_time_s", "ggpt_baseline_scene_time_s"]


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


def reference_rows(scene: Scene, sfm: SfMResult, baseline: BaselineConfig | None = None) -> tuple[dict, Tensor]:
    """AUC@5/10 of the prior and of the classical baseline (``baseline``: its options), and the baseline's
    (N, H, W, 3) points."""
    gt = scene.gt
    row: dict = {}
    m = evaluate_points(scene.prior.points, gt)
    row.update(auc5_prior=m["auc5"], auc10_prior=m["auc10"])
    t = time.perf_counter()
    rec = refine(scene.prior, sfm, "baseline", config=baseline)
    row["baseline_time_s"] = time.perf_counter() - t
    m = evaluate_points(rec.points, gt)
    row.update(auc5_baseline=m["auc5"], auc10_baseline=m["auc10"])
    return row, rec.points


def bench_config(dense_stride: int = 6, max_guidance: int | None = 30_000) -> GGPTRefineConfig:
    """GGPT inference settings of ``ggpt bench refine`` (and of the dev evaluation during training)."""
    return GGPTRefineConfig(dense_stride=dense_stride, max_guidance=max_guidance)


def ggpt_rows(scene: Scene, sfm: SfMResult, net_prior, net_baseline, config: GGPTRefineConfig,
              baseline_points: Tensor | None = None, inputs: tuple[str, ...] = ("prior", "baseline")) -> dict:
    """AUC@5/10 of GGPT on the prior (``auc*_ggpt``) and on the baseline's output (``auc*_ggpt_baseline``).

    Args:
        net_prior, net_baseline: a checkpoint folder or a loaded network per input (None: not run).
        baseline_points: the baseline's output if already computed (else ``dense_input`` computes it).
        inputs: which of the two to run.
    """
    row: dict = {}
    for mode, net in (("prior", net_prior), ("baseline", net_baseline)):
        if net is None or mode not in inputs:
            continue
        suffix = "" if mode == "prior" else "_baseline"
        cfg = replace(config, input=mode)
        t = time.perf_counter()
        if isinstance(net, torch.nn.Module):
            net.eval()
            rec = refine_ggpt(scene.prior, sfm, net, cfg, dense=baseline_points if mode == "baseline" else None)
        else:
            rec = refine(scene.prior, sfm, GGPT_METHODS[mode], checkpoint=net, config=cfg)
        row[f"ggpt{suffix}_scene_time_s"] = time.perf_counter() - t
        m = evaluate_points(rec.points, scene.gt)
        row.update({f"auc5_ggpt{suffix}": m["auc5"], f"auc10_ggpt{suffix}": m["auc10"]})
    return row


def bench_scene(scene: Scene, sfm: SfMResult, source: str, checkpoint: str | None, ggpt_config: GGPTRefineConfig,
                checkpoint_baseline: str | None = None, baseline: BaselineConfig | None = None) -> dict:
    """AUC rows of one scene for every method that can run (GGPT on the prior with ``checkpoint``, on
    the baseline's output, made with ``baseline``'s options, with ``checkpoint_baseline``)."""
    row = {"scene": Path(scene.root).name, "views": len(scene), "xs_source": source, "num_xs": sfm.points.shape[0],
           "linked_pct": float(sfm.guidance_mask.float().mean() * 100)}
    ref, baseline_points = reference_rows(scene, sfm, baseline)
    row.update(ref)
    nets = {}
    for key, path in (("prior", checkpoint), ("baseline", checkpoint_baseline)):
        if path:
            from ggpt.model.checkpoint import load_checkpoint

            nets[key] = nets.get(path) or load_checkpoint(path, ggpt_config.device)
            nets[path] = nets[key]
    row.update(ggpt_rows(scene, sfm, nets.get("prior"), nets.get("baseline"), ggpt_config, baseline_points))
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


def cached_scene_sfm(scene: Scene, source: str, profile: str, cache: str | None) -> tuple[SfMResult, str, float]:
    """``scene_sfm`` through the X_s cache (``train.windows``): SfM results are read from / written to
    ``cache`` (synthetic ones are never cached). Returns X_s, its source and the seconds it took (0 when read)."""
    from ggpt.train.windows import cached_xs_path, load_sfm, save_sfm

    path = cached_xs_path(scene.root, profile, cache) if cache and source != "synthetic" else None
    if path is not None and path.is_file():
        return load_sfm(path), "sfm", 0.0
    t = time.perf_counter()
    sfm, got = scene_sfm(scene, source)
    secs = time.perf_counter() - t
    if path is not None and got == "sfm":
        path.parent.mkdir(parents=True, exist_ok=True)
        save_sfm(sfm, path, {"profile": profile, "scene": str(scene.root), "sfm_time_s": secs, "xs_source": "sfm"})
    return sfm, got, secs


def default_checkpoints(args: argparse.Namespace) -> tuple[str | None, str | None]:
    """GGPT checkpoints for the prior and the baseline input: the flags, else the shipped weights."""
    if args.no_ggpt:
        return None, None
    from ggpt.weights import shipped_checkpoint_for

    prior = args.checkpoint or (None if args.checkpoint_baseline else shipped_checkpoint_for("prior"))
    base = args.checkpoint_baseline or (None if args.checkpoint else shipped_checkpoint_for("baseline"))
    return (str(prior) if prior else None), (str(base) if base else None)


def above_prior(rows: list[dict]) -> dict[str, int]:
    """Per refiner measured on every scene (baseline, ggpt, ggpt_baseline): how many scenes it left above
    the prior's AUC@5 (issue 10's bar for a good prior is 7 of 8)."""
    names = [k[len("auc5_"):] for k in COLUMNS if k.startswith("auc5_") and k != "auc5_prior"]
    return {n: sum(r[f"auc5_{n}"] > r["auc5_prior"] for r in rows) for n in names
            if all(f"auc5_{n}" in r for r in rows)}


def run(args: argparse.Namespace) -> int:
    from ggpt.synth.generate import prior_filename

    cfg = bench_config(args.dense_stride, args.max_guidance or None)
    checkpoint, checkpoint_baseline = default_checkpoints(args)
    prior_name = prior_filename(args.prior_profile)
    rows, timing_case = [], None
    for root in list_scenes(args.data, args.limit):
        if not (root / prior_name).is_file():
            raise FileNotFoundError(f"bench refine: {root / prior_name} does not exist (--prior-profile "
                                    f"{args.prior_profile})")
        scene = read_scene(root, prior_name=prior_name)
        if scene.gt is None or scene.prior is None:
            log.warning("skipping %s: needs ground truth and %s", root, prior_name)
            continue
        sfm, source, sfm_time = cached_scene_sfm(scene, args.xs, args.prior_profile, args.xs_cache)
        row = bench_scene(scene, sfm, source, checkpoint, cfg, checkpoint_baseline,
                          BaselineConfig(precision=args.baseline_precision))
        row["sfm_time_s"] = sfm_time
        rows.append(row)
        log.info("%s", {k: row.get(k) for k in COLUMNS if k in row})
        if timing_case is None or len(scene) > len(timing_case[0]):
            timing_case = (scene, sfm)
    if not rows:
        raise FileNotFoundError(f"bench refine: no usable scenes under {args.data}")
    keys = [k for k in COLUMNS if k.startswith("auc") or k.endswith("time_s")]
    mean = {k: sum(r[k] for r in rows) / len(rows) for k in keys if all(k in r for r in rows)}
    above = above_prior(rows)
    sources = sorted({r["xs_source"] for r in rows})
    result = {"bench": "refine", "data": str(args.data), "xs_source": sources[0] if len(sources) == 1 else "mixed",
              "prior_profile": args.prior_profile, "baseline_precision": args.baseline_precision, "checkpoint": checkpoint, "checkpoint_baseline": checkpoint_baseline,
              "num_scenes": len(rows), **mean, **{f"scenes_above_prior_{k}": v for k, v in above.items()},
              "scenes": rows}
    if not args.no_timing:
        result.update(time_ggpt(*first_views(*timing_case, args.timing_views), checkpoint, args.timing_model, cfg))
    write_json(args.json, result)
    table_rows = rows + [{"scene": "mean", **mean}]
    print(markdown_table(table_rows, [c for c in COLUMNS if any(c in r for r in table_rows)]))
    print("\nscenes above the prior (AUC@5): " + ", ".join(f"{k} {v}/{len(rows)}" for k, v in above.items()))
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
    p.add_argument("--checkpoint", default=None,
                   help="GGPT checkpoint for the prior input (auc*_ggpt); default: the shipped weights")
    p.add_argument("--checkpoint-baseline", default=None,
                   help="GGPT checkpoint for the baseline input (auc*_ggpt_baseline); default: the shipped weights")
    p.add_argument("--no-ggpt", action="store_true", help="skip GGPT accuracy (prior and baseline only)")
    p.add_argument("--baseline-precision", action="store_true",
                   help="the baseline weighs X_s's links by their rays' angle (BaselineConfig.precision)")
    p.add_argument("--prior-profile", default="vggt",
                   help="read prior_NAME.npz (vggt: prior.npz); e.g. pi3, mapanything")
    p.add_argument("--xs-cache", default=None,
                   help="folder that caches each scene's SfM X_s (read if there, written if not)")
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
