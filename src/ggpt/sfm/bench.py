"""Measurements of the SfM stage (``ggpt bench sfm``): BA accuracy and time, DLT vs pycolmap.

Nothing here is asserted by a timed unit test; the commands print a markdown table and write JSON.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from ggpt.types import Cameras

log = logging.getLogger(__name__)


def camera_errors(est: Cameras, gt: Cameras) -> dict[str, float]:
    """Gauge-free camera errors of ``est`` against ``gt``.

    Returns:
        rel_rot_deg: largest rotation error of the relative rotations R_i R_jᵀ over all pairs;
        centre: largest camera-centre error after a Umeyama similarity of the centres (gt units);
        focal_rel: largest relative focal-length error.
    """
    from ggpt.geometry import apply_sim3, umeyama

    Re, Rg = est.R.double(), gt.R.double()
    rel_e = Re[:, None] @ Re[None].transpose(-1, -2)
    rel_g = Rg[:, None] @ Rg[None].transpose(-1, -2)
    d = rel_e @ rel_g.transpose(-1, -2)
    # atan2 of sine and cosine: accurate for small angles, where arccos of the trace is not
    sin = torch.stack([d[..., 2, 1] - d[..., 1, 2], d[..., 0, 2] - d[..., 2, 0], d[..., 1, 0] - d[..., 0, 1]], -1)
    cos = d.diagonal(dim1=-2, dim2=-1).sum(-1) - 1
    rot = float(torch.rad2deg(torch.atan2(sin.norm(dim=-1), cos)).max())
    ce, cg = est.centers.double(), gt.centers.double()
    centre = float((apply_sim3(umeyama(ce, cg), ce) - cg).norm(dim=1).max()) if len(est) >= 3 else float("nan")
    focal = float((est.intrinsics[:, 0, 0].double() / gt.intrinsics[:, 0, 0].double() - 1).abs().max())
    return {"rel_rot_deg": rot, "centre": centre, "focal_rel": focal}


def synthetic_tracks(num_points: int = 20000, num_views: int = 8, noise_px: float = 0.5, width: int = 518,
                     height: int = 388, seed: int = 0) -> tuple[Tensor, Tensor, Tensor, Cameras]:
    """Tracks of random wall points of the box room, seen wherever they project into a view.

    Returns:
        points (M, 3) ground truth, pixels (M, N, 2) with Gaussian noise, visible (M, N), cameras.
    """
    from ggpt.sfm.synthetic import box_cameras, wall_points

    cams = box_cameras(num_views, width, height, seed=seed)
    g = torch.Generator().manual_seed(seed)
    walls = wall_points(cams).reshape(-1, 3)
    X = walls[torch.randint(0, len(walls), (num_points,), generator=g)]
    Xh = torch.cat([X, torch.ones(num_points, 1)], 1).double()
    p = torch.einsum("nij,mj->mni", cams.proj.double(), Xh)
    uv = p[..., :2] / p[..., 2:]
    visible = (p[..., 2] > 0) & (uv[..., 0] >= -0.5) & (uv[..., 0] <= width - 0.5) & (uv[..., 1] >= -0.5) \
        & (uv[..., 1] <= height - 0.5)
    uv = uv + noise_px * torch.randn(uv.shape, generator=g, dtype=torch.float64)
    keep = visible.sum(1) >= 2
    return X[keep], uv[keep].float(), visible[keep], cams


def pycolmap_triangulate(pixels: Tensor, visible: Tensor, cameras: Cameras) -> Tensor:
    """Per-point ``pycolmap.estimate_triangulation`` (LO-RANSAC + non-linear refinement), default options.

    Returns:
        (M, 3) points, NaN where it fails.
    """
    import pycolmap

    from ggpt.io.colmap import COLMAP_PIXEL_SHIFT, colmap_camera, rigid3d

    poses = [rigid3d(e) for e in cameras.extrinsics.double().numpy()]
    cams = [colmap_camera(K, cameras.width, cameras.height, i + 1)
            for i, K in enumerate(cameras.intrinsics.double().numpy())]
    pix = pixels.double().numpy() + COLMAP_PIXEL_SHIFT
    vis = visible.numpy()
    options = pycolmap.EstimateTriangulationOptions()
    out = np.full((len(pix), 3), np.nan)
    for j in range(len(pix)):
        idx = np.nonzero(vis[j])[0]
        res = pycolmap.estimate_triangulation(pix[j, idx], [poses[k] for k in idx], [cams[k] for k in idx], options)
        if res is not None:
            out[j] = res["xyz"]
    return torch.from_numpy(out)


def compare_dlt_with_pycolmap(points: Tensor, pixels: Tensor, visible: Tensor, cameras: Cameras,
                              colmap_points: int = 2000, repeats: int = 5) -> dict[str, float]:
    """Speed and accuracy of the batched DLT against per-point pycolmap triangulation.

    The DLT runs on all tracks; pycolmap on the first ``colmap_points`` (its cost per point is
    constant, so the per-point times compare). Each timing is the best of ``repeats`` runs (the
    machine is shared; the minimum is the least disturbed), as wall time and as CPU time of this
    process (which other processes disturb less; with several torch threads it adds them up).
    Errors are medians over the tracks both solved.

    Args:
        points: (M, 3) ground truth; pixels (M, N, 2); visible (M, N); cameras: the exact cameras.
    Returns:
        wall and CPU microseconds per point and speed-ups, dlt_median_err, colmap_median_err,
        error_ratio (DLT / pycolmap), num_points, num_compared, threads.
    """
    from ggpt.sfm.triangulation import triangulate_dlt

    def best(fn):
        """Best wall and best CPU (process) time of ``repeats`` runs, and the output."""
        wall, cpu, out = [], [], None
        for _ in range(repeats):
            t0, c0 = time.perf_counter(), time.process_time()
            out = fn()
            wall.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
        return min(wall), min(cpu), out

    triangulate_dlt(pixels[:1000], visible[:1000], cameras.proj)  # warm-up
    w_dlt, c_dlt, dlt = best(lambda: triangulate_dlt(pixels, visible, cameras.proj))
    m = min(colmap_points, len(pixels))
    w_ref, c_ref, ref = best(lambda: pycolmap_triangulate(pixels[:m], visible[:m], cameras))
    us = 1e6
    both = torch.isfinite(ref).all(1) & torch.isfinite(dlt[:m]).all(1)
    e_dlt = float((dlt[:m][both].double() - points[:m][both].double()).norm(dim=1).median())
    e_ref = float((ref[both] - points[:m][both].double()).norm(dim=1).median())
    return {"dlt_us_per_point": w_dlt / len(pixels) * us, "colmap_us_per_point": w_ref / m * us,
            "speedup": (w_ref / m) / (w_dlt / len(pixels)),
            "dlt_cpu_us_per_point": c_dlt / len(pixels) * us, "colmap_cpu_us_per_point": c_ref / m * us,
            "speedup_cpu": (c_ref / m) / max(c_dlt / len(pixels), 1e-12),
            "dlt_median_err": e_dlt, "colmap_median_err": e_ref, "error_ratio": e_dlt / e_ref,
            "num_points": len(pixels), "num_compared": int(both.sum()), "threads": torch.get_num_threads()}


def bench_ba_synthetic(num_views: int = 8, width: int = 518, height: int = 388, noise_px: float = 0.5,
                       rot_deg: float = 1.0, trans: float = 0.05, point_noise: float = 0.05,
                       config=None) -> dict[str, float]:
    """BA on the box room: exact matches plus noise, cameras perturbed by ``rot_deg`` / ``trans``.

    Returns:
        timings of the anchor and BA sub-stages, solver statistics and ``camera_errors`` before
        and after BA.
    """
    from dataclasses import replace

    from ggpt.sfm.anchors import saliency, select_anchors
    from ggpt.sfm.bundle_adjustment import bundle_adjust, field_of_view_deg
    from ggpt.sfm.masks import match_masks
    from ggpt.sfm.pipeline import SfMConfig
    from ggpt.sfm.synthetic import box_room, perturb_cameras
    from ggpt.sfm.tracks import tracks_from_anchors

    config = config or SfMConfig()
    room = box_room(num_views, width, height, noise_px=noise_px)
    cams = perturb_cameras(room.cameras, rot_deg, trans)
    prior = room.prior(cams, point_noise=point_noise)
    t0 = time.perf_counter()
    m_ba, _ = match_masks(room.matches, config.masks)
    anchor_view, anchor_pixel = select_anchors(saliency(room.views.gray(), config.anchors.saliency),
                                               room.matches.per_view_any(m_ba), config.anchors)
    tracks = tracks_from_anchors(room.matches, m_ba, anchor_view, anchor_pixel)
    t_anchor = time.perf_counter() - t0
    t0 = time.perf_counter()
    wide = field_of_view_deg(cams, list(range(len(cams)))) >= config.focal_min_fov_deg
    ba = bundle_adjust(cams, prior.points[anchor_view, anchor_pixel[:, 1], anchor_pixel[:, 0]], tracks, None,
                       replace(config.ba, refine_focal=config.ba.refine_focal and wide))
    t_ba = time.perf_counter() - t0
    out = {"time_anchors_s": t_anchor, "time_ba_s": t_ba, "converged": float(ba.converged),
           "iterations": ba.iterations, "num_tracks": ba.num_tracks, "num_observations": ba.num_observations,
           "initial_cost": ba.initial_cost, "final_cost": ba.final_cost}
    out.update({f"prior_{k}": v for k, v in camera_errors(cams, room.cameras).items()})
    out.update({f"ba_{k}": v for k, v in camera_errors(ba.cameras, room.cameras).items()})
    return out


def with_setting(config, text: str):
    """``config`` with one ``KEY=VALUE`` set; KEY is a dotted field path (``ba.rotation_prior_deg``), VALUE
    is parsed as the field's current type (``none`` clears an optional field)."""
    import dataclasses

    key, sep, value = text.partition("=")
    if not sep:
        raise SystemExit(f"--set {text!r}: expected KEY=VALUE, e.g. ba.rotation_prior_deg=2")
    head, _, rest = key.partition(".")
    names = [f.name for f in dataclasses.fields(config)]
    if head not in names:
        raise SystemExit(f"--set {text!r}: {type(config).__name__} has no field {head!r} (fields: {', '.join(names)})")
    current = getattr(config, head)
    if rest:
        if not dataclasses.is_dataclass(current):
            raise SystemExit(f"--set {text!r}: {head!r} is not a group of options")
        return dataclasses.replace(config, **{head: with_setting(current, f"{rest}={value}")})
    if value.lower() == "none":
        new = None
    elif isinstance(current, bool):
        if value.lower() not in ("true", "false", "1", "0"):
            raise SystemExit(f"--set {text!r}: {head} takes true or false")
        new = value.lower() in ("true", "1")
    elif isinstance(current, (int, float)):
        try:
            new = float(value) if isinstance(current, float) else int(value)
        except ValueError:
            raise SystemExit(f"--set {text!r}: {head} takes a number") from None
    elif isinstance(current, tuple):
        new = tuple(v for v in value.split(",") if v)
    else:
        new = value
    return dataclasses.replace(config, **{head: new})


def markdown_table(rows: dict[str, dict[str, float]]) -> str:
    """Rows of name -> {metric: value} as a markdown table (``ggpt.eval.table``)."""
    from ggpt.eval.table import markdown_table as table

    return table([{"run": name, **r} for name, r in rows.items()])


def run_bench(args) -> int:
    """``ggpt bench sfm``: synthetic BA and DLT-vs-pycolmap measurements, and scenes under ``--data``."""
    from ggpt.sfm.bundle_adjustment import BAConfig
    from ggpt.sfm.pipeline import SfMConfig

    rows: dict[str, dict[str, float]] = {}
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    cfg = SfMConfig(ba=BAConfig(loss_scale_px=args.loss_scale), shallow_focal_prior=args.shallow_focal_prior)
    rows["ba_synthetic_8views"] = bench_ba_synthetic(config=cfg)
    rows["dlt_vs_pycolmap"] = compare_dlt_with_pycolmap(*synthetic_tracks(args.dlt_points),
                                                         colmap_points=args.colmap_points)
    dlt = rows["dlt_vs_pycolmap"]
    rows["summary"] = {"dlt_speedup_vs_pycolmap": dlt["speedup"], "dlt_speedup_cpu_vs_pycolmap": dlt["speedup_cpu"],
                       "dlt_median_error_ratio_vs_pycolmap": dlt["error_ratio"]}
    if args.data:
        from ggpt.matching import MatchConfig

        match = MatchConfig(sparse_init=args.sparse_init or bool(args.sparse_matcher),
                            sparse_matcher=args.sparse_matcher or "sift")
        from dataclasses import replace

        from ggpt.matching.learned import DEFAULT_MATCHER

        if (args.matcher or DEFAULT_MATCHER) != "sift":  # learned tracks anchor BA and judge it
            name = args.matcher or DEFAULT_MATCHER
            cfg = replace(cfg, learned_anchors=name, acceptance=replace(cfg.acceptance, evidence_matcher=name))
        for setting in args.set:
            cfg = with_setting(cfg, setting)
        if args.shift_search:
            match = match.with_shift_search(args.shift_search)
        scenes = bench_scenes(args.data, cfg, args.width, match)
        rows.update(scenes)
        rows["summary"].update(scenes.get("mean", {}))
    print(markdown_table(rows))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(rows, indent=2))
    return 0


def bench_scenes(root: str | Path, config, width: int = 518, match=None) -> dict[str, dict[str, float]]:
    """run_sfm on ``root`` or every scene folder under it (prior.npz and ground truth required), with the matcher."""
    from ggpt.io.scene import list_scene_dirs, read_scene
    from ggpt.pipeline import ground

    rows = {}
    for path in list_scene_dirs(root):
        scene = read_scene(path, target_width=width)
        if scene.prior is None or scene.gt is None:
            log.warning("%s: no prior.npz or no ground truth; skipped", path)
            continue
        g = ground(scene.views, scene.prior, match, config)
        matches, res, t_match = g.matches, g.sfm, g.timings["time_matching_s"]
        rep = res.ba_report
        row = {"time_match_s": t_match, **res.timings, "ba_converged": float(res.ba_converged),
               "ba_accepted": float(res.ba_converged), "ba_decision": rep.get("ba_decision"),
               "ba_reason": rep.get("ba_reason"), "ba_obs_per_track": rep.get("ba_obs_per_track"),
               "ba_tracks": rep.get("ba_tracks"), "grounding_rounds": g.timings["grounding_rounds"], "ba_weak_views": len(rep.get("ba_weak_views", [])),
               "ba_depth_relief": rep.get("ba_depth_relief"), "ba_focal": rep.get("ba_focal"),
               "ba_rotation_change_deg": rep.get("ba_rotation_change_deg"),
               "ba_held_back": len(rep.get("ba_held_back_views", [])),
               "ba_rounds": ", ".join(f"{r['ba_decision']} {r['ba_rotation_change_deg']:.2f} deg"
                                      if isinstance(r.get("ba_rotation_change_deg"), float) else str(r["ba_decision"])
                                      for r in g.rounds),
               "ba_heldout_prior_px": rep.get("heldout_prior_px"), "ba_heldout_px": rep.get("heldout_ba_px"),
               "num_points": len(res.points), "xs_obs_per_point": len(res.obs_point) / max(len(res.points), 1),
               "guided_fraction": float(res.guidance_mask.float().mean()), **pair_counts(matches, config)}
        row.update({f"prior_{k}": v for k, v in camera_errors(scene.prior.cameras, scene.gt.cameras).items()})
        row.update({f"ba_{k}": v for k, v in camera_errors(res.cameras, scene.gt.cameras).items()})
        row.update(issue_metrics(scene, matches, res, t_match, g.timings["time_sfm_s"]))
        rows[path.name] = row
    if rows:
        rows["mean"] = mean_row(list(rows.values()))
    return rows


SUMMARY_PREFIXES = ("match_", "pose_auc", "xs_", "prior_accuracy", "time_", "ba_accepted", "ba_obs_per_track",
                    "pairs_")


def mean_row(rows: list[dict]) -> dict:
    """Mean of every summary key over the rows that measured it (None: n/a everywhere)."""
    keys = [k for k in rows[0] if k.startswith(SUMMARY_PREFIXES)]
    out = {}
    for k in keys:
        vals = [float(r[k]) for r in rows if isinstance(r.get(k), (int, float)) and np.isfinite(r[k])]
        out[k] = float(np.mean(vals)) if vals else None
    return out


def pair_counts(matches, config, min_matches: int = 100) -> dict[str, int]:
    """Ordered pairs with at least ``min_matches`` trusted matches under M_BA and under M_DLT."""
    from ggpt.sfm.masks import match_masks

    m_ba, m_dlt = match_masks(matches, config.masks)
    return {f"pairs_{min_matches}_ba": int((m_ba.flatten(1).sum(1) >= min_matches).sum()),
            f"pairs_{min_matches}_dlt": int((m_dlt.flatten(1).sum(1) >= min_matches).sum()),
            "matched_pairs": len(matches.pairs)}


def issue_metrics(scene, matches, res, time_matching_s: float, time_sfm_s: float | None = None) -> dict[str, float]:
    """The stage's headline numbers (percent or seconds) for one scene.

    ``xs_accuracy_1cm``: share of the pixels linked to X_s whose X_s point lies within 1 cm of the
    ground truth there, after a robust Sim3 of X_s to the ground truth on those pixels;
    ``prior_accuracy_1cm``: the same for the prior's points at the same pixels (with their own
    robust Sim3; the similarity of the evaluation, LO-RANSAC with 3 cm inliers, so the errors
    measure the points, not how well the cameras pin down the gauge); ``xs_completeness_1cm``: share of ground-truth points within 1 cm of X_s
    (nearest neighbours); ``xs_pixel_coverage``: share of all pixels linked to X_s.
    """
    from ggpt.eval.metrics import evaluate_sparse, first_observations, pose_auc
    from ggpt.geometry import apply_sim3, robust_sim3
    from ggpt.matching.bench import match_scores

    gt = scene.gt
    has_depth = bool(gt.valid.any())
    na = {k: None for k in ("match_precision_2px", "match_coverage", "xs_accuracy_1cm", "xs_accuracy_5cm",
                            "prior_accuracy_1cm", "prior_accuracy_5cm", "xs_completeness_1cm")}
    out = {k: v for k, v in match_scores(matches, gt).items() if k.startswith("match_")} if has_depth else {}
    out.update({f"{k}_prior": v for k, v in pose_auc(scene.prior.cameras, gt.cameras, (1, 5)).items()})
    out.update({f"{k}_ba": v for k, v in pose_auc(res.cameras, gt.cameras, (1, 5)).items()})
    out["xs_pixel_coverage"] = float(res.guidance_mask.float().mean() * 100)
    out["time_matching_s"] = time_matching_s
    out["time_total_s"] = time_matching_s + (res.timings.get("time_total_s", 0.0) if time_sfm_s is None else time_sfm_s)
    if not has_depth:  # no ground-truth depth: what needs it is not measured (n/a), never 0
        return {**out, **na}
    linked = res.guidance_mask & gt.valid
    ref = gt.points()[linked]
    for name, pts in (("xs", res.guidance[linked]), ("prior", scene.prior.points[linked])):
        if len(ref) < 3:
            out.update({f"{name}_accuracy_1cm": None, f"{name}_accuracy_5cm": None})
            continue
        err = (apply_sim3(robust_sim3(pts, ref), pts) - ref).norm(dim=1)
        out[f"{name}_accuracy_1cm"] = float((err < 0.01).float().mean() * 100)
        out[f"{name}_accuracy_5cm"] = float((err < 0.05).float().mean() * 100)
        if name == "xs":  # the same errors in metres and fractions, as the per-scene rows always had
            out.update({"xs_median_err_m": float(err.median()), "xs_within_1cm": out["xs_accuracy_1cm"] / 100,
                        "xs_within_5cm": out["xs_accuracy_5cm"] / 100})
    view, pix = first_observations(res.obs_point, res.obs_view, res.obs_pixel, len(res.points))
    out["xs_completeness_1cm"] = evaluate_sparse(res.points, view, pix, gt, thresholds=(0.01,))["completeness_1cm"]
    return out


def register_bench(sub) -> None:
    p = sub.add_parser("sfm", help="SfM stage: BA accuracy/time, DLT vs pycolmap speed-up and error ratio")
    p.add_argument("--data", help="folder of scene folders (images/, prior.npz, GT) to run the whole stage on")
    p.add_argument("--json", help="write the measurements here")
    p.add_argument("--dlt-points", type=int, default=200000,
                   help="tracks for the DLT comparison (an 8-view scene triangulates 0.4-1.2 M)")
    p.add_argument("--colmap-points", type=int, default=2000, help="of which pycolmap triangulates this many")
    p.add_argument("--loss-scale", type=float, default=1.0, help="Cauchy scale of BA in pixels")
    p.add_argument("--width", type=int, default=518, help="working width of the scenes (the prior's)")
    p.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    p.add_argument("--sparse-init", action="store_true", help="SIFT + PnP correction of the starting warps")
    p.add_argument("--matcher", default=None, choices=["aliked", "disk", "xfeat", "sift"],
                   help="sparse matcher whose tracks anchor BA and judge it (default: ggpt.matching.learned's)")
    p.add_argument("--sparse-matcher", default=None, choices=["aliked", "disk", "xfeat"],
                   help="correct the starting warps by PnP on this learned matcher's matches")
    p.add_argument("--shift-search", choices=("phase", "ncc"), default=None,
                   help="how the flows' starting warp is shifted globally (default: the matcher's)")
    p.add_argument("--shallow-focal-prior", type=float, default=0.0, metavar="SIGMA",
                   help="refine the focal under a prior of this relative std where the depth relief alone would "
                        "fix it (SfMConfig.shallow_focal_prior; 0: fixed, the default)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="any SfMConfig option, as a dotted path, after --matcher: e.g. ba.rotation_prior_deg=2, "
                        "acceptance.veto_by_sparse=false, learned_band_deg=0 (repeatable; for tuning on --data of "
                        "a dev split)")
    p.set_defaults(func=run_bench)
