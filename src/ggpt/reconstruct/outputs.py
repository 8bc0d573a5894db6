"""What ``ggpt reconstruct`` leaves in DIR, every file written atomically.

```
DIR/
  ff_points.ply      the prior's (feed-forward) dense cloud: colours + "confidence"
  sfm_points.ply     X_s, the sparse grounded cloud, with colours
  ggpt_points.ply    the refined dense cloud: colours + "confidence"
  prior.npz          the prior in the prior format (points, conf, extrinsics, intrinsics)
  refined.npz        the refinement in the same format (``ggpt eval DIR/refined.npz SCENE``)
  depths/NAME.npy    (H, W) z-depth of the refined points in their camera, up to scale; NAME.png colour-mapped
  cameras.json       per view: file, original and working size, K at both, world-to-camera, centre
  sparse/            COLMAP model (cameras.bin, images.bin, points3D.bin) at the original resolution
  images/            the original images the model refers to (converted to 8-bit RGB PNG only where a
                     reader could get them wrong: EXIF rotation, 16-bit, grayscale, alpha, other formats)
  guidance.npz, sfm.json   the SfM stage's arrays and summary (as ``ggpt sfm`` writes them)
  metrics.json       with ground truth: the prior's and the refinement's metrics
  report.html        ``ggpt.report``
  cache/             the stage cache (``--resume``)
```
All clouds and cameras are in one frame: X_s's, which is the prior's frame (or the known poses').
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np
from PIL import Image

from ggpt.geometry.camera import scale_intrinsics, transform_points
from ggpt.io.ply import write_ply
from ggpt.io.prior import write_prior
from ggpt.reconstruct.atomic import atomic_dir, atomic_path, copy_file, write_text
from ggpt.reconstruct.cache import jsonable
from ggpt.types import Cameras, Prior

COPY_AS_IS = (".jpg", ".jpeg", ".png")


def write_outputs(result, colmap_max_points: int = 50000) -> dict[str, Path]:
    """Write every output of a ``ReconstructResult`` into ``result.out``; returns name -> path."""
    from ggpt.sfm.cli import write_sfm

    out = Path(result.out)
    out.mkdir(parents=True, exist_ok=True)
    views, prior, rec, sfm = result.inputs.views, result.prior, result.reconstruction, result.sfm
    paths: dict[str, Path] = {}
    paths["ff_points"] = _ply(out / "ff_points.ply", prior.points, views.images, prior.conf)
    paths["ggpt_points"] = _ply(out / "ggpt_points.ply", rec.points, rec.colors, rec.conf)
    paths["prior"] = _prior(out / "prior.npz", prior)
    paths["refined"] = _prior(out / "refined.npz", Prior(rec.points, rec.conf, rec.cameras))
    paths["depths"] = write_depths(out / "depths", rec.points, rec.cameras, views.names)
    with atomic_dir(out / "images") as tmp:
        names = [export_image(f, tmp) for f in result.inputs.files]
    paths["images"] = out / "images"
    with tempfile.TemporaryDirectory(dir=out, prefix=".sfm-") as t:  # write_sfm's files, each moved into place
        tmp = Path(t)
        write_sfm(tmp, sfm, names, views.original_sizes, colmap_max_points,
                  {**result.timings, "grounding_rounds": len(result.rounds)})
        for name in ("sfm_points.ply", "guidance.npz", "sfm.json"):
            os.replace(tmp / name, out / name)
        with atomic_dir(out / "sparse") as sparse:
            for f in (tmp / "sparse").iterdir():
                os.replace(f, sparse / f.name)
    paths.update({"sfm_points": out / "sfm_points.ply", "guidance": out / "guidance.npz", "sfm": out / "sfm.json",
                  "sparse": out / "sparse"})
    paths["cameras"] = write_text(out / "cameras.json", json.dumps(cameras_summary(rec.cameras, views, names), indent=1))
    if result.metrics is not None:
        paths["metrics"] = write_text(out / "metrics.json", json.dumps(jsonable(result.metrics), indent=1))
    return paths


def _ply(path: Path, points, colors, conf) -> Path:
    with atomic_path(path) as tmp:
        write_ply(tmp, points.reshape(-1, 3).numpy(), colors.reshape(-1, 3).numpy(),
                  {"confidence": conf.reshape(-1).numpy()})
    return path


def _prior(path: Path, prior: Prior) -> Path:
    with atomic_path(path) as tmp:
        write_prior(prior, tmp, compress=False)  # float maps barely compress; zlib cost seconds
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


def cameras_summary(cameras: Cameras, views, names: list[str]) -> dict:
    """cameras.json: conventions and, per view, the intrinsics at both sizes and the pose."""
    per_view = []
    for i, (stem, name, (w0, h0)) in enumerate(zip(views.names, names, views.original_sizes)):
        K = cameras.intrinsics[i].double()
        E = cameras.extrinsics[i].double()
        K0 = scale_intrinsics(K, w0 / cameras.width, h0 / cameras.height)
        per_view.append({"name": stem, "image": f"images/{name}", "original_size": [w0, h0],
                         "working_size": [cameras.width, cameras.height], "K_original": K0.tolist(),
                         "K_working": K.tolist(), "world_to_camera": E.tolist(),
                         "center": cameras.centers[i].tolist()})
    return {"conventions": "OpenCV axes (x right, y down, z forward); world_to_camera 4x4; K with the top-left "
                           "pixel centre at (0, 0) (COLMAP's sparse/ adds 0.5)", "views": per_view}
