"""Prior backend ``file``: any model's output, read from disk.

Accepted (``path``; default: the scene folder's ``prior.npz``):
- a ``.npz`` in the prior format: ``points`` (N, H, W, 3), ``conf`` (N, H, W), ``extrinsics``
  (N, 4, 4) or (N, 3, 4) world-to-camera, ``intrinsics`` (N, 3, 3) at H, W, pixel centre (0, 0).
  VGGT's names ``world_points`` / ``world_points_conf`` are read as ``points`` / ``conf``; instead of
  points a ``depth`` (N, H, W) or (N, H, W, 1) z-depth is unprojected with the cameras; a missing
  confidence is 1 everywhere; an optional ``registered`` (N,) bool marks views the model could not
  place (False: left out of the reconstruction);
- a folder in the official GGPT custom-eval layout: ``prior.npz`` inside it, or else
  ``extrinsics.npy`` + ``intrinsics.npy`` + one ``depths/NAME.npy`` (H, W) per view (optional
  ``conf/NAME.npy``), views in name order.

A prior at another resolution than the scene's working size (same aspect) is resampled by nearest
neighbour (never mixing depths across an edge) and its intrinsics scaled.
"""

from __future__ import annotations

import logging
import zipfile
from pathlib import Path

import numpy as np
import torch

from ggpt.geometry.camera import depth_to_world, scale_intrinsics
from ggpt.io.prior import check_npz, check_registered
from ggpt.types import Cameras, Prior, Scene, ValidationError

log = logging.getLogger(__name__)

POINT_KEYS = ("points", "world_points")
CONF_KEYS = ("conf", "world_points_conf", "confidence")


def predict(scene: Scene, *, device: str = "cpu", intrinsics=None, path: str | Path | None = None) -> Prior:
    """The prior stored at ``path`` for the scene's views (``device`` and ``intrinsics`` are ignored).

    Returns:
        the prior at the scene's working size.
    """
    if path is None:
        if not scene.root or not (Path(scene.root) / "prior.npz").is_file():
            raise ValidationError(f"prior backend 'file': no path given and no prior.npz in "
                                  f"{scene.root or 'the input'}; pass --prior-file PATH (a prior .npz or a folder)")
        path = Path(scene.root) / "prior.npz"
    arrays = read_arrays(Path(path), scene.views.names)
    prior = to_prior(arrays, f"prior {path}")
    return fit_to_views(prior, scene, Path(path))


def read_arrays(path: Path, names: list[str]) -> dict[str, np.ndarray]:
    """points or depth, conf, extrinsics (N, 4, 4), intrinsics (N, 3, 3) from a file or folder."""
    if not path.exists():
        raise FileNotFoundError(f"prior {path} does not exist")
    if path.is_dir():
        if (path / "prior.npz").is_file():
            return read_arrays(path / "prior.npz", names)
        return _read_folder(path, names)
    check_npz(path, "prior")
    try:
        with np.load(path, allow_pickle=False) as data:
            keys = set(data.files)
            out = {k: np.asarray(data[k]) for k in keys}
    except (zipfile.BadZipFile, ValueError, OSError) as exc:
        raise ValidationError(f"prior {path}: not a readable .npz file ({exc})") from exc
    arrays: dict[str, np.ndarray] = {}
    for name, aliases in (("points", POINT_KEYS), ("conf", CONF_KEYS)):
        hit = next((k for k in aliases if k in out), None)
        if hit is not None:
            arrays[name] = out[hit]
    if "points" not in arrays and "depth" in out:
        arrays["depth"] = out["depth"]
    missing = [k for k in ("extrinsics", "intrinsics") if k not in out]
    if "points" not in arrays and "depth" not in arrays:
        missing.insert(0, "points (or world_points, or depth)")
    if missing:
        raise ValidationError(f"prior {path}: missing {', '.join(missing)}; has {sorted(keys)}")
    arrays["extrinsics"], arrays["intrinsics"] = out["extrinsics"], out["intrinsics"]
    if "registered" in out:
        arrays["registered"] = out["registered"]
    return arrays


def _read_folder(path: Path, names: list[str]) -> dict[str, np.ndarray]:
    need = [path / "extrinsics.npy", path / "intrinsics.npy", path / "depths"]
    absent = [p.name for p in need if not p.exists()]
    if absent:
        raise ValidationError(f"prior folder {path}: no prior.npz and no {', '.join(absent)}; expected prior.npz or "
                              "extrinsics.npy + intrinsics.npy + depths/NAME.npy (the custom-eval layout)")
    depth_files = sorted((path / "depths").glob("*.npy"))
    by_stem = {p.stem: p for p in depth_files}
    if set(names) <= set(by_stem):
        depth_files = [by_stem[n] for n in names]
    elif len(depth_files) != len(names):
        raise ValidationError(f"prior folder {path}: {len(depth_files)} depth maps in depths/ for {len(names)} views; "
                              "expected one per view, named like the images")
    depth = np.stack([_load(p, 2, "(H, W) depth") for p in depth_files])
    arrays = {"depth": depth, "extrinsics": _load(path / "extrinsics.npy", 3, "(N, 4, 4)"),
              "intrinsics": _load(path / "intrinsics.npy", None, "(N, 3, 3)")}
    if (path / "conf").is_dir():
        arrays["conf"] = np.stack([_load(path / "conf" / p.name, 2, "(H, W) confidence") for p in depth_files])
    return arrays


def _load(p: Path, ndim: int | None, expected: str) -> np.ndarray:
    if not p.is_file():
        raise ValidationError(f"{p}: missing; expected {expected}")
    try:
        a = np.load(p, allow_pickle=False)
    except (ValueError, OSError) as exc:
        raise ValidationError(f"{p}: not a readable .npy file ({exc}); expected {expected}") from exc
    if ndim is not None and a.ndim != ndim:
        raise ValidationError(f"{p}: shape {a.shape}; expected {expected}")
    return a


def to_prior(arrays: dict[str, np.ndarray], source: str) -> Prior:
    """A validated Prior from raw arrays (depth unprojected; (N, 3, 4) extrinsics completed)."""
    arrays = dict(arrays)
    registered = arrays.pop("registered", None)
    for k, a in arrays.items():
        if not np.issubdtype(a.dtype, np.floating):
            raise ValidationError(f"{source}: '{k}' has dtype {a.dtype}; expected floating point")
    ext = arrays["extrinsics"].astype(np.float32)
    if ext.ndim == 3 and ext.shape[1:] == (3, 4):
        ext = np.concatenate([ext, np.tile(np.array([[[0, 0, 0, 1]]], np.float32), (len(ext), 1, 1))], axis=1)
    K = arrays["intrinsics"].astype(np.float32)
    if K.shape == (3, 3):
        K = np.broadcast_to(K, (len(ext), 3, 3)).copy()
    if "points" in arrays:
        pts = arrays["points"]
        if pts.ndim != 4 or pts.shape[-1] != 3:
            raise ValidationError(f"{source}: points have shape {pts.shape}; expected (N, H, W, 3)")
        points = torch.from_numpy(pts.astype(np.float32))
    else:
        d = arrays["depth"]
        d = d[..., 0] if d.ndim == 4 and d.shape[-1] == 1 else d
        if d.ndim != 3:
            raise ValidationError(f"{source}: depth has shape {arrays['depth'].shape}; expected (N, H, W)")
        if len(d) != len(ext) or len(d) != len(K):
            raise ValidationError(f"{source}: {len(d)} depth maps, {len(ext)} extrinsics, {len(K)} intrinsics; "
                                  "expected one of each per view")
        points = depth_to_world(torch.from_numpy(d.astype(np.float64)), torch.from_numpy(ext).double(),
                                torch.from_numpy(K).double()).float()
    n, h, w, _ = points.shape
    conf = arrays.get("conf")
    if conf is None:
        log.warning("%s: no confidence; using 1 everywhere", source)
        conf_t = torch.ones(n, h, w)
    else:
        conf = conf[..., 0] if conf.ndim == 4 and conf.shape[-1] == 1 else conf
        conf_t = torch.from_numpy(conf.astype(np.float32))
    cams = Cameras(torch.from_numpy(ext), torch.from_numpy(K), w, h, source=source)
    return Prior(points, conf_t, cams, source=source, registered=check_registered(registered, n, source))


def fit_to_views(prior: Prior, scene: Scene, path: Path) -> Prior:
    """The prior at the scene's working size (nearest-neighbour resampling, intrinsics scaled)."""
    v = scene.views
    n, h, w, _ = prior.points.shape
    if n != len(v):
        raise ValidationError(f"prior {path}: {n} point maps; expected {len(v)}, one per view ({', '.join(v.names[:4])}"
                              f"{' ...' if len(v) > 4 else ''})")
    if (w, h) == (v.width, v.height):
        return prior
    if abs(h / w - v.height / v.width) > 0.02:
        raise ValidationError(f"prior {path}: point maps are {w}x{h}; expected the aspect ratio of the working size "
                              f"{v.width}x{v.height}")
    log.info("prior %s: resampling %dx%d -> %dx%d", path, w, h, v.width, v.height)
    ys = np.clip(((np.arange(v.height) + 0.5) * h / v.height).astype(int), 0, h - 1)
    xs = np.clip(((np.arange(v.width) + 0.5) * w / v.width).astype(int), 0, w - 1)
    K = scale_intrinsics(prior.cameras.intrinsics, v.width / w, v.height / h)
    cams = Cameras(prior.cameras.extrinsics, K, v.width, v.height, source=prior.source)
    return Prior(prior.points[:, ys][:, :, xs].contiguous(), prior.conf[:, ys][:, :, xs].contiguous(), cams,
                 source=prior.source, registered=prior.registered)
