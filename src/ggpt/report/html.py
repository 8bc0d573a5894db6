"""``report.html``: one self-contained page (pictures inline as base64 PNG, no script, no network).

Sections: the views; per-stage timings; matching coverage and guidance density per view; the
prior's confidence maps; the camera layout seen from above; with ground truth, the metrics of the
prior and of the refinement and per-view error maps before and after.
"""

from __future__ import annotations

import html
from pathlib import Path

import numpy as np
import torch

from ggpt.reconstruct.atomic import write_text
from ggpt.report import figures as F

METRIC_KEYS = ("auc5", "auc10", "depth_rel", "depth_inlier_1.03", "pose_auc1", "pose_auc5", "pose_auc10",
               "median_error_cm")
ERROR_VMAX_CM = 10.0
STAGE_OF = {"matching": "grounding", "sfm": "grounding", "refine": "refinement"}  # timing name -> cached stage

STYLE = """body{font-family:system-ui,sans-serif;margin:2em;max-width:1200px;color:#222}
h1{font-size:1.5em}h2{font-size:1.15em;margin-top:1.6em;border-bottom:1px solid #ddd}
table{border-collapse:collapse;font-size:.9em}td,th{border:1px solid #ccc;padding:3px 8px;text-align:right}
th{background:#f3f3f3}td:first-child,th:first-child{text-align:left}.thumbs{display:flex;flex-wrap:wrap;gap:8px}
.thumbs figure{margin:0;font-size:.8em;text-align:center}.note{color:#666;font-size:.9em}img{max-width:100%}"""


def _img(b64: str, alt: str) -> str:
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{b64}">'


def _table(rows: list[dict], columns: list[str]) -> str:
    head = "".join(f"<th>{html.escape(c)}</th>" for c in columns)
    body = []
    for r in rows:
        cells = []
        for c in columns:
            v = r.get(c)
            cells.append(f"<td>{'n/a' if v is None else (f'{v:.2f}' if isinstance(v, float) else html.escape(str(v)))}</td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    return f"<table><tr>{head}</tr>{''.join(body)}</table>"


def per_view_errors(points: torch.Tensor, cameras, gt) -> np.ndarray:
    """(N, H, W) point error in cm after the robust Sim3 of the metrics; NaN where GT is invalid."""
    from ggpt.eval.metrics import align_to_gt

    al = align_to_gt(points, gt, cameras.extrinsics)
    err = (al.points - gt.points()).norm(dim=-1) * 100
    return torch.where(gt.valid, err, torch.full_like(err, float("nan"))).numpy()


def build_report(result) -> str:
    """The HTML text of the report for a ``ReconstructResult``."""
    views, prior, sfm, rec = result.inputs.views, result.prior, result.sfm, result.reconstruction
    names = views.names
    n = len(names)
    parts = [f"<h1>ggpt reconstruct: {html.escape(str(result.inputs.root))}</h1>",
             f"<p>{n} views at {views.width}x{views.height} (working size); prior "
             f"<b>{html.escape(prior.source or 'n/a')}</b>, refiner <b>{html.escape(rec.method)}</b>; "
             f"{len(sfm.points)} X_s points; bundle adjustment "
             f"{'accepted' if sfm.ba_converged else 'not accepted (prior cameras kept)'}"
             f"{': ' + html.escape(str(sfm.ba_report.get('ba_reason', ''))) if sfm.ba_report.get('ba_reason') else ''}.</p>"]
    if result.inputs.warnings:
        parts.append("<p class=note>" + "<br>".join(html.escape(w) for w in result.inputs.warnings) + "</p>")
    if result.unregistered:
        parts.append("<p class=note>views the prior could not place, left out of the reconstruction: "
                     + ", ".join(html.escape(u["name"]) for u in result.unregistered) + "</p>")
    if sfm.excluded_views:
        parts.append("<p class=note>views left out of BA and DLT (no trusted matches): "
                     + ", ".join(html.escape(names[i]) for i in sfm.excluded_views) + "</p>")

    parts.append("<h2>Views</h2><div class=thumbs>" + "".join(
        f"<figure>{_img(F.image_base64(views.images[i].numpy()), names[i])}<figcaption>{html.escape(names[i])} "
        f"({views.original_sizes[i][0]}x{views.original_sizes[i][1]})</figcaption></figure>" for i in range(n))
        + "</div>")

    timings = {k[5:-2]: float(v) for k, v in result.timings.items() if k.startswith("time_") and k != "time_total_s"}
    cached = set(result.cached)
    rows = [{"stage": k, "seconds": v, "note": "from the cache" if STAGE_OF.get(k, k) in cached else ""}
            for k, v in timings.items()]
    parts.append("<h2>Timings</h2>" + _table(rows, ["stage", "seconds", "note"])
                 + _img(F.timings_figure(timings), "timings"))

    coverage = np.asarray(result.coverage, dtype=float) * 100
    density = sfm.guidance_mask.float().mean((1, 2)).numpy() * 100
    parts.append("<h2>Matching coverage and guidance density</h2><p class=note>coverage: pixels with a trusted "
                 "match (M_DLT) to at least one other view; density: pixels linked to an X_s point.</p>"
                 + _img(F.per_view_bars(names, {"matching coverage": coverage, "guidance density": density},
                                        "% of pixels"), "coverage"))
    parts.append("<h2>Confidence</h2>" + _img(F.maps_figure(np.log(prior.conf.clamp_min(1e-6).numpy()), names,
                                                            "prior confidence (log)", label="log confidence"),
                                              "prior confidence")
                 + _img(F.maps_figure(sfm.guidance_mask.float().numpy(), names, "guidance mask (X_s links)",
                                      cmap="gray", vmin=0, vmax=1), "guidance"))

    cams = {"prior": prior.cameras.extrinsics.numpy(), "final": rec.cameras.extrinsics.numpy()}
    sample = sfm.points.numpy()
    if len(sample) > 20000:
        sample = sample[np.random.default_rng(0).choice(len(sample), 20000, replace=False)]
    parts.append("<h2>Camera layout (from above)</h2>" + _img(F.camera_layout_figure(cams, sample, names), "cameras"))

    if result.metrics is not None and result.inputs.gt is not None:
        gt = result.inputs.gt
        rows = [{"": label, **{k: result.metrics[key].get(k) for k in METRIC_KEYS}}
                for label, key in (("prior", "prior"), (f"refined ({rec.method})", "refined"))]
        before = per_view_errors(prior.points, prior.cameras, gt)
        after = per_view_errors(rec.points, rec.cameras, gt)
        parts.append("<h2>Against ground truth</h2><p class=note>percent, except depth_rel and median error (cm); "
                     "robust Sim3 to the ground truth first (as ggpt eval).</p>" + _table(rows, ["", *METRIC_KEYS])
                     + _img(F.error_maps_figure(before, after, names, ERROR_VMAX_CM), "error maps"))
    return (f"<!doctype html><html><head><meta charset=utf-8><title>ggpt report</title><style>{STYLE}</style>"
            f"</head><body>{''.join(parts)}</body></html>")


def write_report(result, path: str | Path) -> Path:
    """Write ``report.html`` atomically; returns its path."""
    return write_text(path, build_report(result))
