"""Prior files: ``.npz`` with points (N,H,W,3), conf (N,H,W), extrinsics (N,4,4), intrinsics (N,3,3),
optionally ``registered`` (N,) bool (False: a view the backend could not place) and ``names`` (N,) the
views' image stems (``ggpt eval`` matches views by them)."""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
import torch

from ggpt.types import Cameras, Prior, ValidationError

PRIOR_KEYS = ("points", "conf", "extrinsics", "intrinsics")


def read_prior(path: str | Path) -> Prior:
    """Read and validate a prior ``.npz`` (every failure names the file and what was expected)."""
    path = Path(path)
    check_npz(path, "prior")
    try:
        with np.load(path, allow_pickle=False) as data:
            missing = [k for k in PRIOR_KEYS if k not in data]
            if missing:
                raise ValidationError(f"prior {path}: missing keys {missing}; expected {list(PRIOR_KEYS)}")
            arrays = {k: np.asarray(data[k]) for k in PRIOR_KEYS}
            registered = np.asarray(data["registered"]) if "registered" in data else None
    except (zipfile.BadZipFile, ValueError, OSError) as exc:
        if isinstance(exc, ValidationError):
            raise
        raise ValidationError(f"prior {path}: not a readable .npz file ({exc})") from exc
    for k, a in arrays.items():
        if not np.issubdtype(a.dtype, np.floating):
            raise ValidationError(f"prior {path}: '{k}' has dtype {a.dtype}; expected floating point")
    pts = arrays["points"]
    if pts.ndim != 4 or pts.shape[-1] != 3:
        raise ValidationError(f"prior {path}: 'points' has shape {pts.shape}; expected (N, H, W, 3)")
    n, h, w, _ = pts.shape
    src = f"prior {path}"
    cams = Cameras(torch.from_numpy(arrays["extrinsics"].astype(np.float32)),
                   torch.from_numpy(arrays["intrinsics"].astype(np.float32)), w, h, source=src)
    return Prior(torch.from_numpy(pts.astype(np.float32)), torch.from_numpy(arrays["conf"].astype(np.float32)), cams,
                 source=src, registered=check_registered(registered, n, src))


def check_npz(path: Path, what: str) -> None:
    """Fail with one line when ``path`` is missing or not a zip archive (a truncated or corrupt .npz)."""
    if not path.exists():
        raise FileNotFoundError(f"{what} {path} does not exist")
    if not zipfile.is_zipfile(path):
        raise ValidationError(f"{what} {path}: not a readable .npz file (not a whole zip archive: truncated, "
                              "corrupt or another format)")


def check_registered(registered: np.ndarray | None, n: int, source: str) -> torch.Tensor | None:
    """A prior file's optional ``registered`` array as an (n,) bool tensor, checked."""
    if registered is None:
        return None
    if registered.dtype != np.bool_ or registered.shape != (n,):
        raise ValidationError(f"{source}: 'registered' has shape {registered.shape} dtype {registered.dtype}; "
                              f"expected ({n},) bool, one flag per view")
    return torch.from_numpy(registered)


def read_names(path: str | Path) -> list[str] | None:
    """The views' names stored in a prior ``.npz`` (None when it has none)."""
    with np.load(path, allow_pickle=False) as data:
        return [str(x) for x in data["names"]] if "names" in data else None


def write_prior(prior: Prior, path: str | Path, compress: bool = True, names: list[str] | None = None) -> None:
    """Write a prior ``.npz`` (float32 points; the reader accepts any float dtype), with its
    ``registered`` flags when it has them and the views' ``names`` when given."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    save = np.savez_compressed if compress else np.savez
    extra = {} if prior.registered is None else {"registered": prior.registered.numpy()}
    if names is not None:
        extra["names"] = np.array(names, dtype=str)
    save(path, points=prior.points.numpy().astype(np.float32), conf=prior.conf.numpy().astype(np.float32),
         extrinsics=prior.cameras.extrinsics.numpy().astype(np.float32),
         intrinsics=prior.cameras.intrinsics.numpy().astype(np.float32), **extra)
