"""Training windows with realistic guidance: rendered sequences whose X_s comes from the real SfM stage.

A training window is a scene folder written by ``write_sequence`` (images, exact depth, cameras and
the priors of every profile) plus, beside it, ``xs_<profile>.pt``: the SfM result of the real stage
(``ggpt.pipeline.ground``: dense matching, BA, DLT; one grounding round, as ``ggpt bench refine``
runs it) computed once from that profile's prior. Each window gets one profile (index modulo the
profiles), so a set of windows covers all of them at one SfM run per window.

The same cache serves evaluation scenes (dev split, and bench scenes for the final numbers only):
``cache_scene_xs(scene_root, profile, cache_root)`` writes ``xs_<profile>.pt`` under a mirror of the
scene's path, never into the data folder.

Generation is resumable: a window whose ``xs_<profile>.pt`` exists is skipped; a window whose
scene folder is finished (``done.json``) is not rendered again.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ggpt.types import Cameras, SfMResult

log = logging.getLogger(__name__)

FAMILIES = ("indoor", "object")
PROFILE_ORDER = ("vggt", "pi3", "mapanything")
MIN_VIEWS, MAX_VIEWS = 4, 16
XS_VERSION = 1


@dataclass
class WindowSpec:
    """One training window: family, views, prior profile and the seed that renders it."""

    index: int
    family: str
    num_views: int
    profile: str
    seed: int

    @property
    def name(self) -> str:
        return f"{self.index:06d}"


def window_spec(index: int, families: tuple[str, ...] = FAMILIES, profiles: tuple[str, ...] = PROFILE_ORDER,
                min_views: int = MIN_VIEWS, max_views: int = MAX_VIEWS) -> WindowSpec:
    """The deterministic spec of window ``index``: families and profiles alternate, views in [min, max]."""
    from ggpt.synth.generate import hash_seed

    seed = hash_seed("train-window", index)
    n = int(np.random.default_rng(seed).integers(min_views, max_views + 1))
    return WindowSpec(index, families[index % len(families)], n, profiles[(index // len(families)) % len(profiles)],
                      seed)


def xs_filename(profile: str) -> str:
    return f"xs_{profile}.pt"


def save_sfm(sfm: SfMResult, path: str | Path, meta: dict | None = None) -> Path:
    """Write an SfM result compactly: the guidance map only at linked pixels (written atomically)."""
    path = Path(path)
    mask = sfm.guidance_mask
    data = {
        "version": XS_VERSION,
        "extrinsics": sfm.cameras.extrinsics, "intrinsics": sfm.cameras.intrinsics,
        "width": sfm.cameras.width, "height": sfm.cameras.height,
        "points": sfm.points, "colors": sfm.colors, "obs_point": sfm.obs_point, "obs_view": sfm.obs_view,
        "obs_pixel": sfm.obs_pixel, "guidance_mask": mask, "guidance_values": sfm.guidance[mask],
        "excluded_views": list(sfm.excluded_views), "ba_converged": bool(sfm.ba_converged),
        "timings": dict(sfm.timings), "meta": meta or {},
    }
    tmp = path.with_suffix(".tmp")
    torch.save(data, tmp)
    tmp.replace(path)
    return path


def load_sfm(path: str | Path) -> SfMResult:
    """Read a file written by ``save_sfm``."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"cached X_s {path} does not exist")
    d = torch.load(path, weights_only=False)
    if not isinstance(d, dict) or d.get("version") != XS_VERSION:
        from ggpt.types import ValidationError

        raise ValidationError(f"cached X_s {path}: not a version-{XS_VERSION} file written by save_sfm")
    mask = d["guidance_mask"]
    guidance = torch.zeros(*mask.shape, 3)
    guidance[mask] = d["guidance_values"]
    cams = Cameras(d["extrinsics"], d["intrinsics"], int(d["width"]), int(d["height"]))
    return SfMResult(cams, d["points"], d["colors"], d["obs_point"], d["obs_view"], d["obs_pixel"], guidance, mask,
                     list(d["excluded_views"]), bool(d["ba_converged"]), dict(d["timings"]))


def real_sfm(views, prior) -> tuple[SfMResult, float]:
    """X_s from the real SfM stage (one grounding round, as ``ggpt bench refine``) and its seconds."""
    from ggpt.pipeline import GroundingConfig, ground

    t = time.perf_counter()
    res = ground(views, prior, config=GroundingConfig(max_rounds=1)).sfm
    return res, time.perf_counter() - t


def make_window(spec: WindowSpec, out: str | Path) -> Path:
    """Render (unless done) window ``spec`` under ``out`` and cache its real-SfM X_s beside it."""
    from ggpt.io.scene import read_scene
    from ggpt.synth.generate import (
        is_done,
        prior_filename,
        render_sequence,
        write_sequence,
    )

    root = Path(out) / spec.name
    xs_path = root / xs_filename(spec.profile)
    if xs_path.is_file():
        return root
    if not is_done(root):
        seq = render_sequence(spec.family, spec.num_views, spec.seed)
        write_sequence(seq, root, meta={"profile": spec.profile, "window": spec.index})
    scene = read_scene(root, prior_name=prior_filename(spec.profile))
    sfm, secs = real_sfm(scene.views, scene.prior)
    save_sfm(sfm, xs_path, {"profile": spec.profile, "family": spec.family, "views": spec.num_views,
                            "sfm_time_s": secs, "xs_source": "sfm"})
    log.info("window %s (%s, %d views, %s): %d X_s points in %.0f s", spec.name, spec.family, spec.num_views,
             spec.profile, sfm.points.shape[0], secs)
    return root


def cached_xs_path(scene_root: str | Path, profile: str, cache_root: str | Path) -> Path:
    """Where the X_s of a scene folder is cached: ``cache_root / split-parent / split / scene / xs_<profile>.pt``
    (the last three parts of the scene's path, e.g. ``dev/indoor-8/0000``)."""
    parts = Path(scene_root).resolve().parts[-3:]
    return Path(cache_root).joinpath(*parts) / xs_filename(profile)


def cache_scene_xs(scene_root: str | Path, profile: str, cache_root: str | Path) -> Path:
    """Real-SfM X_s of an existing scene folder for one prior profile, cached under ``cache_root``
    (``cached_xs_path``; never inside the data folder). Returns the path (computed unless it exists)."""
    from ggpt.io.scene import read_scene
    from ggpt.synth.generate import prior_filename

    scene_root = Path(scene_root)
    path = cached_xs_path(scene_root, profile, cache_root)
    if path.is_file():
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    scene = read_scene(scene_root, prior_name=prior_filename(profile))
    if scene.prior is None:
        raise FileNotFoundError(f"{scene_root / prior_filename(profile)} does not exist")
    sfm, secs = real_sfm(scene.views, scene.prior)
    save_sfm(sfm, path, {"profile": profile, "scene": str(scene_root), "sfm_time_s": secs, "xs_source": "sfm"})
    log.info("cached X_s of %s (%s): %d points in %.0f s", scene_root, profile, sfm.points.shape[0], secs)
    return path


def write_plan(out: str | Path, specs: list[WindowSpec]) -> None:
    """A JSON list of the windows' specs (family, views, profile) beside them."""
    Path(out).mkdir(parents=True, exist_ok=True)
    (Path(out) / "windows.json").write_text(json.dumps([spec.__dict__ for spec in specs], indent=1))
