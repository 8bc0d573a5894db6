"""View sampling: N cameras with varied baselines, a connected covisibility graph, none inside
geometry and none looking at nothing.

Views are grown one at a time: the first looks at an anchor of the world, each later one steps
away from a random earlier view (step size drawn per sequence, so baselines vary between
sequences) and looks at a surface point that view sees. A candidate is kept only if its low-resolution
depth probe is valid enough, nothing is too close, and it overlaps an earlier view (connectivity by
construction) without duplicating one.
"""

from __future__ import annotations

from dataclasses import dataclass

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
    """

    width: int = 518
    height: int = 388
    fov_deg: tuple[float, float] = (55.0, 75.0)
    probe_width: int = 80
    min_overlap: float = 0.2
    max_overlap: float = 0.92
    max_tries: int = 300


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
    def __init__(self, renderer: Renderer, K: np.ndarray, cfg: ViewSampling):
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
                                    (torch.tensor(E_b, dtype=torch.float32), torch.tensor(self.K, dtype=torch.float32)))
        return float(cov.float().sum() / (d_a > 0).sum().clamp_min(1))


def _intrinsics(rng: np.random.Generator, cfg: ViewSampling) -> np.ndarray:
    fov = np.deg2rad(rng.uniform(*cfg.fov_deg))
    f = cfg.width / 2 / np.tan(fov / 2)
    cx = (cfg.width - 1) / 2 + rng.normal(0, 0.01 * cfg.width)
    cy = (cfg.height - 1) / 2 + rng.normal(0, 0.01 * cfg.height)
    return np.array([[f, 0, cx], [0, f, cy], [0, 0, 1]], np.float64)


def _propose(world: World, rng, accepted, probe: _Probe, relax: float):
    meta = world.meta
    if world.family == "object":
        c0, ext = meta["center"], meta["extent"]
        a = meta["arc_start"] + rng.uniform(0, meta["arc"])
        r = rng.uniform(*meta["radius"])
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
    probe = _Probe(renderer, K, cfg)
    accepted: list[tuple[np.ndarray, torch.Tensor]] = []
    tries = 0
    while len(accepted) < n:
        tries += 1
        if tries > cfg.max_tries * n:
            raise RuntimeError(f"view sampling: found only {len(accepted)} of {n} views in the {world.family} world")
        relax = 1.0 if tries < cfg.max_tries * (len(accepted) + 1) / 2 else 0.5
        center, target = _propose(world, rng, accepted, probe, relax)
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
