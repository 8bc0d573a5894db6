"""What ``ggpt reconstruct`` leaves in DIR, every file written atomically.

```
DIR/
  ff_points.ply      the prior's (feed-forward) dense cloud: colours + "confidence"
  sfm_points.ply     X_s, the sparse grounded cloud, with colours and "confidence" = observations per point
  ggpt_points.ply    the refined dense cloud: colours + "confidence"
  prior.npz          the prior in the prior format (points, conf, extrinsics, intrinsics, the views' names)
  refined.npz        the refinement in the same format (``ggpt eval DIR/refined.npz SCENE``)
  depths/NAME.npy    (H, W) z-depth of the refined points in their camera, up to scale; NAME.png colour-mapped
  cameras.json       per view: file, original and working size, K at both, world-to-camera, centre;
                     "registered": false (and no pose) for a view the prior could not place
  sparse/            COLMAP model (cameras.bin, images.bin, points3D.bin) at the original resolution
  images/            the original images the model refers to (converted to 8-bit RGB PNG only where a
                     reader could get them wrong: EXIF rotation, 16-bit, grayscale, alpha, other formats)
  sfm.json           what grounding did: BA's decision and reason, rounds, counts, coverage, timings
  metrics.json       with ground truth: the prior's and the refinement's metrics
  report.html        ``ggpt.report``
  cache/             the stage cache (``--resume``)
```
All clouds and cameras are in one frame: X_s's, which is the prior's frame (or the known poses').
Views the prior could not place are in none of the clouds, maps, ``sparse/`` or ``images/``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from ggpt.geometry.camera import scale_intrinsics, transform_points
from ggpt.io.ply import write_ply
from ggpt.io.prior import write_prior
from ggpt.io.sfm import colmap_subset
from ggpt.reconstruct.atomic import atomic_dir, atomic_path, copy_file, write_text
from ggpt.reconstruct.cache import jsonable
from ggpt.types import Cameras, Prior

COPY_AS_IS = (".jpg", ".jpeg", ".png")


def write_outputs(result, colmap_max_points: int = 50000) -> dict[str, Path]:
    """Write every output of a ``ReconstructResult`` into ``result.out``; returns name -> path."""
    out = Path(result.out)
    out.mkdir(parents=True, exist_ok=True)
    views, prior, rec, sfm = result.inputs.views, result.prior, result.reconstruction, result.sfm
    paths: dict[str, Path] = {}
    paths["ff_points"] = _ply(out / "ff_points.ply", prior.points, views.images, prior.conf)
    paths["ggpt_points"] = _ply(out / "ggpt_points.ply", rec.points, rec.colors, rec.conf)
    paths["prior"] = _prior(out / "prior.npz", prior, views.names)
    paths["refined"] = _prior(out / "refined.npz", Prior(rec.points, rec.conf, rec.cameras), views.names)
    paths["depths"] = write_depths(out / "depths", rec.points, rec.cameras, views.names)
    with atomic_dir(out / "images") as tmp:
        names = [export_image(f, tmp) for f in result.inputs.files]
    paths["images"] = out / "images"
    paths["sfm_points"] = _ply(out / "sfm_points.ply", sfm.points, sfm.colors, track_lengths(sfm).float())
    paths["sparse"] = write_sparse(out / "sparse", sfm, names, views.original_sizes, colmap_max_points)
    paths["sfm"] = write_text(out / "sfm.json", json.dumps(jsonable(sfm_summary(result)), indent=1))
    paths["cameras"] = write_text(out / "cameras.json", json.dumps(
        cameras_summary(rec.cameras, views, names, result.unregistered), indent=1))
    if result.metrics is not None:
        paths["metrics"] = write_text(out / "metrics.json", json.dumps(jsonable(result.metrics), indent=1))
    return paths


def _ply(path: Path, points, colors, conf) -> Path:
    with atomic_path(path) as tmp:
        write_ply(tmp, points.reshape(-1, 3).numpy(), colors.reshape(-1, 3).numpy(),
                  {"confidence": conf.reshape(-1).numpy()})
    return path


def track_lengths(sfm) -> torch.Tensor:
    """(M,) observations per X_s point (the sparse cloud's "confidence" property)."""
    return torch.bincount(sfm.obs_point, minlength=len(sfm.points))


def write_sparse(folder: Path, sfm, names: list[str], sizes: list[tuple[int, int]], max_points: int) -> Path:
    """The COLMAP model (binary) of the SfM result at the original image sizes, at most ``max_points``
    points (a seeded subset of X_s with their observations; ``sfm_points.ply`` has them all)."""
    from ggpt.io.colmap import write_colmap

    keep = colmap_subset(len(sfm.points), max_points)
    remap = torch.full((len(sfm.points),), -1, dtype=torch.long)
    remap[keep] = torch.arange(len(keep))
    obs = remap[sfm.obs_point] >= 0
    with atomic_dir(folder) as tmp:
        write_colmap(tmp, sfm.cameras, names, sizes, sfm.points[keep], sfm.colors[keep], remap[sfm.obs_point[obs]],
                     sfm.obs_view[obs], sfm.obs_pixel[obs])
    return folder


def sfm_summary(result) -> dict:
    """sfm.json: what grounding did (BA's decision and reason, rounds, counts) and the timings."""
    sfm = result.sfm
    return {**result.timings, "ba_converged": sfm.ba_converged, "ba": sfm.ba_report, "rounds": result.rounds,
            "excluded_views": sfm.excluded_views, "unregistered_views": [u["name"] for u in result.unregistered],
            "num_points": len(sfm.points),
            "num_observations": len(sfm.obs_point), "guided_fraction": float(sfm.guidance_mask.float().mean()),
            "matching_coverage": {n: float(c) for n, c in zip(result.inputs.views.names, result.coverage)}}


def _prior(path: Path, prior: Prior, names: list[str]) -> Path:
    with atomic_path(path) as tmp:
        write_prior(prior, tmp, compress=False, names=names)  # float maps barely compress; zlib cost seconds
    return path


def depth_maps(points, cameras: Cameras):
    """(N, H, W) z-depth of world point maps (N, H, W, 3) in their own cameras."""
    n, h, w, _ = points.shape
    return transform_points(cameras.extrinsics, points.reshape(n, -1, 3))[..., 2].reshape(n, h, w)


def write_depths(folder: Path, points, cameras: Cameras, names: list[str]) -> Path:
    """``NAME.npy`` float32 depth and ``NAME.png`` (turbo colour map, near = red... far = blue)."""
    import matplotlib

    depth = depth_maps(points, cameras).numpy().astype(np.float32)
    cmap = matplotlib.colormaps["turbo_r"]
    with atomic_dir(folder) as tmp:
        for name, d in zip(names, depth):
            np.save(tmp / f"{name}.npy", d)
            ok = np.isfinite(d) & (d > 0)
            lo, hi = (np.percentile(d[ok], [2, 98]) if ok.any() else (0.0, 1.0))
            rgb = cmap(np.clip((d - lo) / max(hi - lo, 1e-9), 0, 1))[..., :3]
            rgb[~ok] = 0
            Image.fromarray((rgb * 255 + 0.5).astype(np.uint8)).save(tmp / f"{name}.png")
    return folder


def needs_conversion(path: Path) -> bool:
    """Whether a COLMAP reader could read this image wrong (EXIF rotation, not 8-bit RGB, other format)."""
    if path.suffix.lower() not in COPY_AS_IS:
        return True
    with Image.open(path) as im:
        orientation = im.getexif().get(0x0112, 1)
        return im.mode != "RGB" or orientation not in (0, 1)


def export_image(src: Path, folder: Path) -> str:
    """Copy (or convert to 8-bit RGB PNG) one original image into ``folder``; returns its file name."""
    from ggpt.io.images import read_image, write_image

    if not needs_conversion(src):
        copy_file(src, folder / src.name)
        return src.name
    name = f"{src.stem}.png"
    arr, _ = read_image(src, target_width=None)
    write_image(folder / name, arr)
    return name


def cameras_summary(cameras: Cameras, views, names: list[str], unregistered: list[dict] = ()) -> dict:
    """cameras.json: conventions and, per view in input order, the intrinsics at both sizes and the
    pose; a view the prior could not place (``unregistered``, see ``ReconstructResult``) has none."""
    missing = {u["index"]: u for u in unregistered}
    placed = iter(range(len(views)))
    per_view = []
    for k in range(len(views) + len(missing)):
        if k in missing:
            w0, h0 = missing[k]["original_size"]
            per_view.append({"name": missing[k]["name"], "registered": False, "original_size": [w0, h0]})
            continue
        i = next(placed)
        stem, name, (w0, h0) = views.names[i], names[i], views.original_sizes[i]
        K = cameras.intrinsics[i].double()
        E = cameras.extrinsics[i].double()
        K0 = scale_intrinsics(K, w0 / cameras.width, h0 / cameras.height)
        per_view.append({"name": stem, "registered": True, "image": f"images/{name}", "original_size": [w0, h0],
                         "working_size": [cameras.width, cameras.height], "K_original": K0.tolist(),
                         "K_working": K.tolist(), "world_to_camera": E.tolist(),
                         "center": cameras.centers[i].tolist()})
    return {"conventions": "OpenCV axes (x right, y down, z forward); world_to_camera 4x4; K with the top-left "
                           "pixel centre at (0, 0) (COLMAP's sparse/ adds 0.5)", "views": per_view}
