"""The long split: one walk-through sequence per family, rendered once at its longest length.

``ggpt synth benchmark --split long --out DIR`` writes, per family (``indoor``: a suite of rooms,
``outdoor``: a winding lane, ``ggpt.synth.suite``) and sequence, ``DIR/<family>-<N>/<id>/`` for every N of
``--views`` (default 32, 50, 100). The longest is rendered (``render_long``); each shorter one is its
first N views (``prefix``): the same images, depths and cameras, and every prior the slice of the
longest one's (simulated once on all views), so a prefix scene is exactly what a user who stopped
filming earlier would have, with the prior of the full sequence.

Besides the usual scene folder each has ``covisibility.npy`` (N, N), the walk's directed probe overlap
(``Walk.overlap``), and its ``done.json`` the walk's overlap summary (``walk.overlap_stats``); the longest
one's top-down picture is ``DIR/walk_<family>_<id>.png``.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np
import torch

from ggpt.prior.simulated import PROFILES
from ggpt.synth.generate import HEIGHT, WIDTH, Sequence, get_capture, simulate_priors
from ggpt.synth.render import Renderer
from ggpt.synth.suite import lane_world, suite_world
from ggpt.synth.views import ViewSampling
from ggpt.synth.walk import Walk, sample_walk
from ggpt.synth.world import World
from ggpt.types import GroundTruth, Scene, Views

log = logging.getLogger(__name__)

LONG_FAMILIES = ("indoor", "outdoor")
LONG_VIEWS = (32, 50, 100)
VIEWS_PER_CELL = {"indoor": 10, "outdoor": 8}  # views a room / a lane leg takes, about (sizes the world)


def long_world(family: str, seed: int, num_views: int) -> World:
    """The world of a long sequence: enough rooms or lane legs for ``num_views`` views, and two spare."""
    if family not in LONG_FAMILIES:
        raise ValueError(f"long split: family {family!r} is not one of {LONG_FAMILIES}")
    cells = int(np.ceil(num_views / VIEWS_PER_CELL[family])) + 2
    rng = np.random.default_rng(seed)
    return suite_world(rng, cells) if family == "indoor" else lane_world(rng, cells)


@dataclass
class LongSequence:
    """A rendered walk-through: the sequence (scene and priors), its walk, its world and the seconds each
    step took (``seconds``: world and walk, render, priors)."""

    sequence: Sequence
    walk: Walk
    world: World
    seconds: dict[str, float] = field(default_factory=dict)


def render_long(family: str, num_views: int, seed: int, width: int = WIDTH, height: int = HEIGHT,
                profiles: tuple[str, ...] = tuple(PROFILES), max_attempts: int = 6) -> LongSequence:
    """Render a deterministic walk-through of ``num_views`` views of a long ``family`` world from ``seed``.

    Field of view and principal point are drawn as for the family's benchmark scenes (``Capture.fov_deg``);
    if a world admits no walk (its route too short, a doorway too tight), the next world of the same seed
    stream is used.
    """
    cfg = ViewSampling(width=width, height=height, fov_deg=get_capture(family).fov_deg)
    t0 = time.perf_counter()
    for attempt in range(max_attempts):
        world_seed = seed * 1000 + attempt
        try:
            world = long_world(family, world_seed, num_views)
            renderer = Renderer(world)
            rng = np.random.default_rng([world_seed, num_views])
            walk = sample_walk(world, renderer, num_views, rng, cfg)
            break
        except RuntimeError as exc:
            log.info("long %s seed %d attempt %d: %s", family, seed, attempt, exc)
    else:
        raise RuntimeError(f"render_long: no walk of {num_views} views for {family} seed {seed} after "
                           f"{max_attempts} worlds")
    t1 = time.perf_counter()
    cams = walk.cameras
    images, depths = [], []
    for i in range(num_views):
        img, d = renderer.render(cams.extrinsics[i].numpy(), cams.intrinsics[i].numpy(), width, height, rng)
        images.append(img)
        depths.append(d)
    images_t = torch.from_numpy(np.round(np.stack(images) * 255) / 255).float()  # 8-bit, as written
    gt = GroundTruth(torch.from_numpy(np.stack(depths)), cams)
    views = Views(images_t, [f"{i:06d}" for i in range(num_views)], [(width, height)] * num_views)
    t2 = time.perf_counter()
    priors = simulate_priors(gt, images_t, seed, profiles)
    seconds = {"world_and_walk": t1 - t0, "render": t2 - t1, "priors": time.perf_counter() - t2}
    return LongSequence(Sequence(Scene(views, gt, priors.get("vggt")), priors, family, seed), walk, world,
                        {k: round(v, 1) for k, v in seconds.items()})


def prefix(seq: Sequence, n: int) -> Sequence:
    """The first ``n`` views of a sequence: its views, ground truth and every prior sliced (not re-simulated)."""
    if not 0 < n <= len(seq.scene):
        raise ValueError(f"prefix: {n} views asked of a {len(seq.scene)}-view sequence")
    idx = list(range(n))
    priors = {name: p.subset(idx) for name, p in seq.priors.items()}
    scene = Scene(seq.scene.views.subset(idx), seq.scene.gt.subset(idx), priors.get("vggt"))
    return Sequence(scene, priors, seq.family, seq.seed)
