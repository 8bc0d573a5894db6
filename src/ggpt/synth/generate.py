"""One synthetic sequence, end to end: world -> cameras -> renders + exact depth -> simulated priors.

A benchmark family is a world family shot in a certain way (``Capture``): ``indoor``, ``outdoor`` and
``object`` with the free camera walk at 55 to 75 degrees; ``ring``, a ring world shot from a camera ring
at 15 to 45 degrees; ``realistic``, indoor and object worlds at 15 to 90 degrees with the photometric
effects of real photos (``ggpt.synth.photometric``).
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ggpt.prior.simulated import PROFILES, simulate_prior
from ggpt.synth.families import make_world
from ggpt.synth.photometric import Photometric, degrade
from ggpt.synth.render import CameraModel, Renderer
from ggpt.synth.views import RingSampling, ViewSampling, sample_cameras, sample_ring
from ggpt.types import GroundTruth, Prior, Scene, Views

log = logging.getLogger(__name__)

WIDTH, HEIGHT = 518, 388
DONE = "done.json"


@dataclass
class Capture:
    """How a benchmark family shoots its worlds.

    Attributes:
        worlds: the world families (``make_world``) it draws from; a split alternates them by index.
        fov_deg: range of the horizontal field of view, drawn per sequence.
        ring: cameras on a ring around the object (``sample_ring``), else the free walk (``sample_cameras``).
        camera: the renderer's camera model (None: its defaults).
        photometric: per-view degradations after rendering (None: none).
        fit_object: object-world cameras stand farther at a narrow field of view (``ViewSampling.fit_object``).
    """

    worlds: tuple[str, ...]
    fov_deg: tuple[float, float] = (55.0, 75.0)
    ring: RingSampling | None = None
    camera: CameraModel | None = None
    photometric: Photometric | None = None
    fit_object: bool = False


CAPTURES: dict[str, Capture] = {
    "indoor": Capture(("indoor",)),
    "outdoor": Capture(("outdoor",)),
    "object": Capture(("object",)),
    "ring": Capture(("ring",), fov_deg=(15.0, 45.0), ring=RingSampling(), camera=CameraModel(meter_surface=True)),
    "realistic": Capture(("indoor", "object"), fov_deg=(15.0, 90.0), photometric=Photometric(), fit_object=True),
}


def get_capture(family: str) -> Capture:
    if family not in CAPTURES:
        raise ValueError(f"unknown benchmark family {family!r}; expected one of {sorted(CAPTURES)}")
    return CAPTURES[family]


@dataclass
class Sequence:
    """A rendered sequence and its simulated priors (``scene.prior`` is the ``vggt`` one)."""

    scene: Scene
    priors: dict[str, Prior]
    family: str
    seed: int


def render_sequence(family: str, num_views: int, seed: int, width: int = WIDTH, height: int = HEIGHT,
                    profiles: tuple[str, ...] = tuple(PROFILES), camera: CameraModel | None = None,
                    max_attempts: int = 8, world: str | None = None, capture: Capture | None = None) -> Sequence:
    """Render a deterministic sequence of ``num_views`` views of a ``family`` world from ``seed``.

    ``world`` picks one of the family's world families (default its first); ``capture`` replaces the
    family's ``Capture``. If the world admits no valid set of views (rare), the next world of the same
    seed stream is used.
    """
    capture = capture or get_capture(family)
    world = world or capture.worlds[0]
    if world not in capture.worlds:
        raise ValueError(f"render_sequence: family {family!r} draws {capture.worlds}, not {world!r} worlds")
    cfg = ViewSampling(width=width, height=height, fov_deg=capture.fov_deg, fit_object=capture.fit_object)
    camera = camera or capture.camera
    for attempt in range(max_attempts):
        world_seed = seed * 1000 + attempt
        scene_world = make_world(world, world_seed)
        renderer = Renderer(scene_world)
        rng = np.random.default_rng([world_seed, num_views])
        try:
            cams = (sample_ring(scene_world, num_views, rng, cfg, capture.ring) if capture.ring is not None else
                    sample_cameras(scene_world, renderer, num_views, rng, cfg))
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
    if capture.photometric is not None:  # its own stream: the geometry and the clean renders stay as they are
        photo_rng = np.random.default_rng([world_seed, num_views, 1])
        images = [degrade(img, photo_rng, capture.photometric) for img in images]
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
