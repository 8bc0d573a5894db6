"""View sampling: N cameras with varied baselines, a connected covisibility graph, none inside
geometry and none looking at nothing.

Views are grown one at a time: the first looks at an anchor of the world, each later one steps
away from a random earlier view (step size drawn per sequence, so baselines vary between
sequences) and looks at a surface point that view sees. A candidate is kept only if its low-resolution
depth probe is valid enough, nothing is too close, and it overlaps an earlier view (connectivity by
construction) without duplicating one.

Ring worlds are shot differently (``sample_ring``): views on a circle around the object, a drawn
angular spacing apart, at the distance where the object fills a drawn part of the image.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import torch

from ggpt.synth.correspondence import gt_correspondences
from ggpt.synth.render import Renderer
from ggpt.synth.world import World
from ggpt.types import Cameras


@dataclass
class ViewSampling:
    """Options of ``sample_cameras``.

    Attributes:
        width, height: image size of the cameras.
        fov_deg: range of the horizontal field of view.
        probe_width: width of the depth probe used to accept candidates.
        min_overlap: a new view must see at least this fraction of its pixels in some earlier view.
        max_overlap: ... and at most this fraction in every earlier view (no duplicates); a world's
            ``meta["max_overlap"]`` overrides it.
        max_tries: candidates per view before giving up.
        fit_object: scale object-world camera distances by tan(32.5 deg) / tan(fov / 2), so that at any
            field of view the object fills the frame as at the default one (narrow-FOV sequences).
    """

    width: int = 518
    height: int = 388
    fov_deg: tuple[float, float] = (55.0, 75.0)
    probe_width: int = 80
    min_overlap: float = 0.2
    max_overlap: float = 0.92
    max_tries: int = 300
    fit_object: bool = False


@dataclass
class RingSampling:
    """Options of ``sample_ring``: cameras on a circle around the object, looking at its centre.

    Attributes:
        spacing_deg: range of the angle between neighbouring views, drawn per sequence (capped at 360 / N).
        fill: range of the fraction of the image width (or 0.9 of its height, if that binds) that the
            object's widest view spans, drawn per sequence; it sets the ring radius.
        elevation_deg: range of the ring's elevation above the object centre, drawn per sequence.
        radius_jitter: per-view relative std of the radius.
        height_jitter: per-view std of the height, as a fraction of the radius.
        azimuth_jitter_deg: per-view std of the angle around the ring.
        roll_deg: per-view std of the camera roll.
        target_jitter: per-view std of the look-at point, as a fraction of the object extent.
    """

    spacing_deg: tuple[float, float] = (20.0, 45.0)
    fill: tuple[float, float] = (0.5, 0.8)
    elevation_deg: tuple[float, float] = (5.0, 30.0)
    radius_jitter: float = 0.03
    height_jitter: float = 0.02
    azimuth_jitter_deg: float = 1.0
    roll_deg: float = 2.0
    target_jitter: float = 0.03


def look_at(center: np.ndarray, target: np.ndarray, roll: float = 0.0, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """(4, 4) world-to-camera of a camera at ``center`` looking at ``target`` (OpenCV axes, world z up)."""
    z = np.asarray(target, np.float64) - np.asarray(center, np.float64)
    z /= np.linalg.norm(z)
    x = np.cross(-np.asarray(up, np.float64), z)
    if np.linalg.norm(x) < 1e-6:
        x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    c, s = np.cos(roll), np.sin(roll)
    x, y = c * x + s * y, -s * x + c * y
    R = np.stack([x, y, z])
    E = np.eye(4)
    E[:3, :3] = R
    E[:3, 3] = -R @ np.asarray(center, np.float64)
    return E


class _Probe:
    """Low-resolution depth of candidate views and their overlap; ``rel_tol`` is the occlusion test's
    depth tolerance (``gt_correspondences``), made tighter for far cameras so that the back of a
    distant object does not count as seen."""

    def __init__(self, renderer: Renderer, K: np.ndarray, cfg: ViewSampling, rel_tol: float = 0.02):
        self.rel_tol = rel_tol
        self.r = renderer
        self.w = min(cfg.probe_width, cfg.width)
        self.s = self.w / cfg.width
        self.h = max(8, int(round(cfg.height * self.s)))
        self.K = K.copy()
        self.K[:2] *= self.s
        self.K[:2, 2] = (K[:2, 2] + 0.5) * self.s - 0.5  # pixel centres at (0, 0)

    def depth(self, E: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(self.r.depth(E, self.K, self.w, self.h))

    def overlap(self, d_a, E_a, d_b, E_b) -> float:
        _, cov = gt_correspondences(d_a, d_b, (torch.tensor(E_a, dtype=torch.float32), torch.tensor(self.K, dtype=torch.float32)),
                                    (torch.tensor(E_b, dtype=torch.float32), torch.tensor(self.K, dtype=torch.float32)),
                                    rel_tol=self.rel_tol)
        return float(cov.float().sum() / (d_a > 0).sum().clamp_min(1))


def _intrinsics(rng: np.random.Generator, cfg: ViewSampling) -> np.ndarray:
    fov = np.deg2rad(rng.uniform(*cfg.fov_deg))
    f = cfg.width / 2 / np.tan(fov / 2)
    cx = (cfg.width - 1) / 2 + rng.normal(0, 0.01 * cfg.width)
    cy = (cfg.height - 1) / 2 + rng.normal(0, 0.01 * cfg.height)
    return np.array([[f, 0, cx], [0, f, cy], [0, 0, 1]], np.float64)


def _fov_scale(K: np.ndarray, width: int) -> float:
    """tan(32.5 deg) / tan(fov / 2): how much farther a camera of intrinsics K must stand than at 65 deg."""
    return float(np.tan(np.deg2rad(32.5)) / (width / 2 / K[0, 0]))


def _propose(world: World, rng, accepted, probe: _Probe, relax: float, distance_scale: float = 1.0):
    meta = world.meta
    if world.family == "object":
        c0, ext = meta["center"], meta["extent"]
        a = meta["arc_start"] + rng.uniform(0, meta["arc"])
        r = rng.uniform(*meta["radius"]) * distance_scale
        center = c0 + np.array([r * np.cos(a), r * np.sin(a), rng.uniform(-0.3, 0.6) * ext])
        target = c0 + rng.normal(0, 0.08 * ext, 3)
        return center, target
    lo, hi = world.free_box
    if not accepted:
        center = rng.uniform(lo, hi)
        center[2] = rng.uniform(*meta["height"])
        target = world.anchors[rng.integers(len(world.anchors))] + rng.normal(0, 0.3, 3)
        return center, target
    E, d = accepted[rng.integers(len(accepted))]
    parent_center = -E[:3, :3].T @ E[:3, 3]
    step = meta["step"] * rng.uniform(0.3, 1.0) * relax
    direction = rng.normal(size=3)
    direction[2] *= 0.3
    direction /= np.linalg.norm(direction)
    center = parent_center + step * direction
    center[2] = np.clip(center[2], *meta["height"])
    h, w = d.shape
    ys, xs = torch.nonzero(d[h // 5: h - h // 5, w // 5: w - w // 5] > 0, as_tuple=True)
    if len(ys) == 0:
        return center, world.anchors[rng.integers(len(world.anchors))]
    k = rng.integers(len(ys))
    y, x = int(ys[k]) + h // 5, int(xs[k]) + w // 5
    ray = np.linalg.inv(probe.K) @ np.array([x, y, 1.0]) * float(d[y, x])
    target = E[:3, :3].T @ (ray - E[:3, 3])
    return center, target


def sample_cameras(world: World, renderer: Renderer, n: int, rng: np.random.Generator,
                   cfg: ViewSampling | None = None) -> Cameras:
    """N cameras for a world (see the module docstring); raises RuntimeError if the world is too hard."""
    cfg = cfg or ViewSampling()
    meta = world.meta
    if world.family == "object":
        meta.setdefault("arc_start", rng.uniform(0, 2 * np.pi))
    K = _intrinsics(rng, cfg)
    scale = _fov_scale(K, cfg.width) if cfg.fit_object and world.family == "object" else 1.0
    if scale != 1.0:  # the studio grows with the distance, else far cameras would leave the free box
        c, ext = meta["center"], meta["extent"]
        world = replace(world, free_box=np.array([c - 3 * scale * ext, c + 3 * scale * ext], np.float32),
                        meta={**meta, "max_median_depth": meta["max_median_depth"] * scale})
        meta = world.meta
    probe = _Probe(renderer, K, cfg, rel_tol=0.02 / scale)
    accepted: list[tuple[np.ndarray, torch.Tensor]] = []
    tries = 0
    while len(accepted) < n:
        tries += 1
        if tries > cfg.max_tries * n:
            raise RuntimeError(f"view sampling: found only {len(accepted)} of {n} views in the {world.family} world")
        relax = 1.0 if tries < cfg.max_tries * (len(accepted) + 1) / 2 else 0.5
        center, target = _propose(world, rng, accepted, probe, relax, scale)
        if not world.camera_ok(center) or np.linalg.norm(target - center) < 0.3:
            continue
        E = look_at(center, target, roll=rng.normal(0, np.deg2rad(2.0)))
        d = probe.depth(E)
        valid = d > 0
        if valid.float().mean() < meta["min_valid"]:
            continue
        dv = d[valid]
        if torch.quantile(dv, 0.02) < meta["min_depth"] or dv.median() > meta["max_median_depth"]:
            continue
        if accepted:
            ov = [probe.overlap(d, E, da, Ea) for Ea, da in accepted]
            if max(ov) < cfg.min_overlap * relax or max(ov) > meta.get("max_overlap", cfg.max_overlap):
                continue
        accepted.append((E, d))
    ext = torch.tensor(np.stack([E for E, _ in accepted]), dtype=torch.float32)
    intr = torch.tensor(K, dtype=torch.float32).expand(n, 3, 3).clone()
    return Cameras(ext, intr, cfg.width, cfg.height)


def ring_radius(vertices: np.ndarray, center: np.ndarray, azimuths: np.ndarray, K: np.ndarray, width: int,
                height: int, fill: float) -> float:
    """The distance at which the object's widest view spans ``fill`` of the image width.

    Args:
        vertices: (V, 3) the object's vertices.
        center: (3,) the point the cameras look at.
        azimuths: (N,) camera angles around the vertical axis (radians).
        K: (3, 3) intrinsics; fill: target fraction of the width.
    Returns:
        the radius, made larger if the object would span more than 0.9 of the image height.
    """
    v = vertices - center
    across = np.stack([-np.sin(azimuths), np.cos(azimuths)], 1)  # (N, 2) horizontal image direction
    wide = float(np.ptp(v[:, :2] @ across.T, axis=0).max())
    tall = float(np.ptp(v[:, 2]))
    return max(wide * K[0, 0] / (fill * width), tall * K[1, 1] / (0.9 * height))


def sample_ring(world: World, n: int, rng: np.random.Generator, cfg: ViewSampling | None = None,
                ring: RingSampling | None = None) -> Cameras:
    """N cameras on a ring around ``world.meta["center"]``, in order along it (see ``RingSampling``).

    Intrinsics are drawn once per sequence from ``cfg.fov_deg``; neighbouring views are one drawn spacing
    apart, so N views span (N - 1) spacings, at most one full turn.
    """
    cfg = cfg or ViewSampling()
    ring = ring or RingSampling()
    c0, ext = np.asarray(world.meta["center"], np.float64), float(world.meta["extent"])
    K = _intrinsics(rng, cfg)
    spacing = np.deg2rad(min(rng.uniform(*ring.spacing_deg), 360.0 / n))
    fill = rng.uniform(*ring.fill)
    elevation = np.deg2rad(rng.uniform(*ring.elevation_deg))
    start, turn = rng.uniform(0, 2 * np.pi), rng.choice([-1.0, 1.0])
    azimuths = start + turn * spacing * np.arange(n) + np.deg2rad(ring.azimuth_jitter_deg) * rng.normal(size=n)
    radius = ring_radius(world.vertices.astype(np.float64), c0, azimuths, K, cfg.width, cfg.height, fill)
    radii = radius * (1 + ring.radius_jitter * rng.normal(size=n))
    heights = radius * (np.tan(elevation) + ring.height_jitter * rng.normal(size=n))
    rolls = np.deg2rad(ring.roll_deg) * rng.normal(size=n)
    targets = c0 + ring.target_jitter * ext * rng.normal(size=(n, 3))
    centers = c0 + np.stack([radii * np.cos(azimuths), radii * np.sin(azimuths), heights], 1)
    ext_m = np.stack([look_at(c, t, roll) for c, t, roll in zip(centers, targets, rolls)])
    intr = torch.tensor(K, dtype=torch.float32).expand(n, 3, 3).clone()
    return Cameras(torch.tensor(ext_m, dtype=torch.float32), intr, cfg.width, cfg.height)
