"""The stage cache in ``DIR/cache/``: what each finished stage produced, keyed by what it depended on.

Each stage writes ``<stage>.npz`` (its tensors, uncompressed, exact) and then ``<stage>.json`` (its
key and everything else: reports, timings, flags). Both are written atomically and the JSON last,
so a stage counts as finished only when both are whole. A stage's key hashes its own options and
the key of the stage before it, so a changed option invalidates that stage and every later one.
With ``resume`` a stage whose key matches is loaded instead of run; without it every stage runs
and overwrites its entry.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ggpt.reconstruct.atomic import atomic_path, write_text
from ggpt.types import Cameras, Prior, Reconstruction, SfMResult


def stage_key(parent: str, **options: Any) -> str:
    """sha1 of the parent key and the stage's options (dataclasses, dicts, paths, numbers)."""
    payload = json.dumps({"parent": parent, **{k: jsonable(v) for k, v in options.items()}}, sort_keys=True)
    return hashlib.sha1(payload.encode()).hexdigest()


def jsonable(v: Any) -> Any:
    """A JSON-safe copy: dataclasses and dicts recursively, tensors/arrays as lists, NaN/inf as None."""
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return {f.name: jsonable(getattr(v, f.name)) for f in dataclasses.fields(v)}
    if isinstance(v, dict):
        return {str(k): jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [jsonable(x) for x in v]
    if isinstance(v, torch.Tensor):
        return jsonable(v.tolist())
    if isinstance(v, np.ndarray):
        return jsonable(v.tolist())
    if isinstance(v, (np.bool_, bool)):
        return bool(v)
    if isinstance(v, (np.integer, int)):
        return int(v)
    if isinstance(v, (np.floating, float)):
        f = float(v)
        return f if math.isfinite(f) else None
    if isinstance(v, Path):
        return str(v)
    return v if v is None or isinstance(v, str) else repr(v)


class StageCache:
    """Stage entries in one folder (see the module docstring)."""

    def __init__(self, root: str | Path, resume: bool):
        self.root = Path(root)
        self.resume = resume

    def load(self, stage: str, key: str) -> tuple[dict[str, np.ndarray], dict] | None:
        """The stage's arrays and metadata when resuming and its key matches, else None."""
        meta_path, arrays_path = self.root / f"{stage}.json", self.root / f"{stage}.npz"
        if not self.resume or not meta_path.is_file() or not arrays_path.is_file():
            return None
        try:
            meta = json.loads(meta_path.read_text())
        except (OSError, ValueError):
            return None
        if meta.get("key") != key:
            return None
        with np.load(arrays_path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
        return arrays, meta.get("meta", {})

    def save(self, stage: str, key: str, arrays: dict[str, np.ndarray], meta: dict) -> None:
        """Write the stage's entry (arrays first, then the JSON that marks it finished)."""
        self.root.mkdir(parents=True, exist_ok=True)
        (self.root / f"{stage}.json").unlink(missing_ok=True)
        with atomic_path(self.root / f"{stage}.npz") as tmp:
            np.savez(tmp, **arrays)
        write_text(self.root / f"{stage}.json", json.dumps({"key": key, "meta": jsonable(meta)}, indent=1))


def cameras_arrays(c: Cameras, prefix: str = "") -> dict[str, np.ndarray]:
    return {f"{prefix}extrinsics": c.extrinsics.numpy(), f"{prefix}intrinsics": c.intrinsics.numpy(),
            f"{prefix}size": np.array([c.width, c.height])}


def cameras_from(a: dict[str, np.ndarray], prefix: str = "") -> Cameras:
    w, h = (int(x) for x in a[f"{prefix}size"])
    return Cameras(torch.from_numpy(a[f"{prefix}extrinsics"]), torch.from_numpy(a[f"{prefix}intrinsics"]), w, h)


def prior_arrays(p: Prior) -> dict[str, np.ndarray]:
    extra = {} if p.registered is None else {"registered": p.registered.numpy()}
    return {"points": p.points.numpy(), "conf": p.conf.numpy(), **cameras_arrays(p.cameras), **extra}


def prior_from(a: dict[str, np.ndarray], source: str = "") -> Prior:
    reg = torch.from_numpy(a["registered"]) if "registered" in a else None
    return Prior(torch.from_numpy(a["points"]), torch.from_numpy(a["conf"]), cameras_from(a), source=source,
                 registered=reg)


SFM_TENSORS = ("points", "colors", "obs_point", "obs_view", "obs_pixel", "guidance", "guidance_mask")


def sfm_arrays(s: SfMResult) -> tuple[dict[str, np.ndarray], dict]:
    """An SfMResult as arrays and JSON metadata (exact: the tensors keep their dtypes)."""
    arrays = {k: getattr(s, k).numpy() for k in SFM_TENSORS}
    arrays.update(cameras_arrays(s.cameras))
    meta = {"excluded_views": s.excluded_views, "ba_converged": s.ba_converged, "timings": s.timings,
            "ba_report": s.ba_report}
    return arrays, meta


def sfm_from(a: dict[str, np.ndarray], meta: dict) -> SfMResult:
    t = {k: torch.from_numpy(a[k]) for k in SFM_TENSORS}
    return SfMResult(cameras_from(a), **t, excluded_views=list(meta["excluded_views"]),
                     ba_converged=bool(meta["ba_converged"]), timings=dict(meta["timings"]),
                     ba_report=dict(meta["ba_report"]))


def reconstruction_arrays(r: Reconstruction) -> dict[str, np.ndarray]:
    return {"points": r.points.numpy(), "conf": r.conf.numpy(), "colors": r.colors.numpy(), **cameras_arrays(r.cameras)}


def reconstruction_from(a: dict[str, np.ndarray], method: str) -> Reconstruction:
    return Reconstruction(torch.from_numpy(a["points"]), torch.from_numpy(a["conf"]), cameras_from(a),
                          torch.from_numpy(a["colors"]), method=method)
