"""One synthetic sequence, end to end: world -> cameras -> renders + exact depth -> simulated priors."""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ggpt.prior.simulated import PROFILES, simulate_prior
from ggpt.synth.families import make_world
from ggpt.synth.render import CameraModel, Renderer
from ggpt.synth.views import ViewSampling, sample_cameras
from ggpt.types import GroundTruth, Prior, Scene, Views

log = logging.getLogger(__name__)

WIDTH, HEIGHT = 518, 388
DONE = "done.json"


@dataclass
class Sequence:
    """A rendered sequence and its simulated priors (``scene.prior`` is the ``vggt`` one)."""

    scene: Scene
    priors: dict[str, Prior]
    family: str
    seed: int


def render_sequence(family: str, num_views: int, seed: int, width: int = WIDTH, height: int = HEIGHT,
                    profiles: tuple[str, ...] = tuple(PROFILES), camera: CameraModel | None = None,
                    max_attempts: int = 8) -> Sequence:
    """Render a deterministic sequence of ``num_views`` views of a ``family`` world from ``seed``.

    If the world admits no valid set of views (rare), the next world of the same seed stream is used.
    """
    for attempt in range(max_attempts):
        world_seed = seed * 1000 + attempt
        world = make_world(family, world_seed)
        renderer = Renderer(world)
        rng = np.random.default_rng([world_seed, num_views])
        try:
            cams = sample_cameras(world, renderer, num_views, rng, ViewSampling(width=width, height=height))
            break
        except RuntimeError as exc:
            log.info("seed %d attempt %d: %s", seed, attempt, exc)
    else:
        raise RuntimeError(f"render_sequence: no valid views for {family} seed {seed} after {max_attempts} worlds")
    images, depths = [], []
    for i in range(num_views):
        img, d = renderer.render(cams.extrinsics[i].numpy(), cams.intrinsics[i].numpy(), width, height, rng, camera)
        images.append(img)
        depths.append(d)
    # 8-bit, as written: a prior re-simulated from the scene folder is then identical
    images_t = torch.from_numpy(np.round(np.stack(images) * 255) / 255).float()
    gt = GroundTruth(torch.from_numpy(np.stack(depths)), cams)
    names = [f"{i:06d}" for i in range(num_views)]
    views = Views(images_t, names, [(width, height)] * num_views)
    priors = simulate_priors(gt, images_t, seed, profiles)
    scene = Scene(views, gt, priors.get("vggt"))
    return Sequence(scene, priors, family, seed)


def simulate_priors(gt: GroundTruth, images: torch.Tensor, seed: int, profiles: tuple[str, ...] = tuple(PROFILES)
                    ) -> dict[str, Prior]:
    """The simulated prior of every profile for a synthetic sequence (holes are background)."""
    n = gt.depths.shape[0]
    return {name: simulate_prior(gt, images, name, seed=hash_seed(seed, n, name), far_background=True)
            for name in profiles}


def profiles_version() -> int:
    """A checksum of every simulated-prior profile (scores are recomputed when it changes)."""
    return hash_seed(*(f"{k}={v}" for k, v in sorted(PROFILES.items())))


def hash_seed(*parts) -> int:
    """A stable 32-bit seed from ints and strings (Python's hash() is salted per process)."""
    import zlib

    return zlib.crc32("/".join(str(p) for p in parts).encode()) & 0x7FFFFFFF


def prior_filename(profile: str) -> str:
    """``prior.npz`` for vggt, ``prior_<name>.npz`` for the others (DESIGN section 3 plus the extras)."""
    return "prior.npz" if profile == "vggt" else f"prior_{profile}.npz"


def write_sequence(seq: Sequence, root: str | Path, compress: bool = False, meta: dict | None = None) -> Path:
    """Write a scene folder with every prior, then a ``done.json`` marker (resumable generation)."""
    from ggpt.io.prior import write_prior
    from ggpt.io.scene import write_scene

    root = Path(root)
    scene = Scene(seq.scene.views, seq.scene.gt, None, str(root))
    write_scene(scene, root)
    for name, prior in seq.priors.items():
        write_prior(prior, root / prior_filename(name), compress=compress)
    info = {"family": seq.family, "seed": seq.seed, "num_views": len(seq.scene), **(meta or {})}
    (root / DONE).write_text(json.dumps(info))
    return root


def is_done(root: str | Path) -> bool:
    return (Path(root) / DONE).exists()
