"""Walk-through cameras: a hand-held walk along a world's route, spaced by the views' own overlap.

The route (``world.meta["route"]``, corners of a polyline over free floor) gets rounded corners
(``Route``); a camera at arc length s stands on it, swayed sideways and bobbing a little, and looks
towards the route a little ahead, turned left and right and up and down by slow sine waves
(``WalkStyle``, phases drawn per sequence). Views are placed one after the other: the next one is the
farthest candidate along the route (candidates every few centimetres) that still overlaps the previous
one by a target drawn per view (``WalkStyle.overlap``), measured with the low-resolution depth probe of
``ggpt.synth.views``. So neighbours overlap by about that much whatever the geometry (small steps towards
a near wall, large ones down a long room), and views further apart share less and less.

Overlap of a pair: the mean of the two directed probe overlaps (share of the valid probe pixels of one
view seen unoccluded in the other, ``views._Probe.overlap``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ggpt.synth.render import Renderer
from ggpt.synth.views import ViewSampling, _intrinsics, _Probe, look_at
from ggpt.synth.world import World
from ggpt.types import Cameras


@dataclass(frozen=True)
class WalkStyle:
    """How a walk-through moves and looks. Lengths in metres along the route, angles in degrees.

    Attributes:
        height: range of the eye height, drawn per sequence.
        bob: amplitude of the up-and-down around it; bob_period its wavelength.
        weave: amplitude of the sideways sway off the route; weave_period its wavelength.
        offset: range of a constant sideways offset off the route, drawn per sequence (either side).
        yaw: amplitude of looking left and right of the walking direction; yaw_period its wavelength.
        pitch: range of the mean pitch (negative: looking down), drawn per sequence.
        pitch_amp, pitch_period: the slow variation around it.
        roll: amplitude of the roll; roll_period its wavelength.
        look_ahead: the walking direction points at the route this far ahead (turns begin before corners).
        corner_radius: route corners are arcs of this radius (at most 0.45 of the shorter leg).
        overlap: range of the overlap with the previous view, drawn per view.
        spacing: candidate positions along the route.
        min_step, max_step: a view lies this far along the route from the previous one at least / at most.
        min_overlap: when even the nearest candidate misses the target (a sharp turn), it is taken if it
            overlaps the previous view at least this much.
    """

    height: tuple[float, float]
    bob: float
    weave: float
    weave_period: float
    offset: tuple[float, float]
    yaw: float
    yaw_period: float
    pitch: tuple[float, float]
    pitch_amp: float
    pitch_period: float
    roll: float
    look_ahead: float
    corner_radius: float
    overlap: tuple[float, float] = (0.72, 0.8)
    spacing: float = 0.04
    min_step: float = 0.1
    max_step: float = 1.0
    min_overlap: float = 0.5
    bob_period: float = 1.7
    roll_period: float = 2.3


WALK_STYLES = {
    "indoor": WalkStyle(height=(1.45, 1.65), bob=0.03, weave=0.12, weave_period=3.0, offset=(0.0, 0.1), yaw=8.0,
                        yaw_period=7.0, pitch=(-10.0, -4.0), pitch_amp=3.0, pitch_period=8.0, roll=1.5,
                        look_ahead=1.2, corner_radius=0.9, spacing=0.04, min_step=0.1, max_step=1.0),
    "outdoor": WalkStyle(height=(1.55, 1.75), bob=0.03, weave=0.3, weave_period=9.0, offset=(0.0, 0.5), yaw=12.0,
                         yaw_period=12.0, pitch=(-5.0, 0.0), pitch_amp=4.0, pitch_period=15.0, roll=1.5,
                         look_ahead=4.0, corner_radius=3.0, spacing=0.1, min_step=0.3, max_step=3.0),
}


class Route:
    """A polyline with circular arcs at its corners, sampled densely, parametrised by arc length.

    Args:
        corners: (P, 2) corner points; repeated and collinear points are allowed.
        radius: corner arcs' radius, at most 0.45 of the shorter neighbouring leg (per corner).
        step: sampling distance of the straight parts and arcs.
    """

    def __init__(self, corners: np.ndarray, radius: float, step: float = 0.02):
        c = np.asarray(corners, np.float64)
        keep = np.r_[True, np.linalg.norm(np.diff(c, axis=0), axis=1) > 1e-9]
        c = c[keep]
        if len(c) < 2:
            raise ValueError(f"Route: needs two distinct corners, got {len(c)}")
        pts = [c[0]]
        for i in range(1, len(c) - 1):
            u, v = c[i] - c[i - 1], c[i + 1] - c[i]
            lu, lv = np.linalg.norm(u), np.linalg.norm(v)
            u, v = u / lu, v / lv
            turn = float(np.arctan2(u[0] * v[1] - u[1] * v[0], u @ v))
            if abs(turn) < 1e-6:
                continue
            r = min(radius, 0.45 * min(lu, lv) / np.tan(abs(turn) / 2))
            tangent = r * np.tan(abs(turn) / 2)
            a = c[i] - u * tangent
            centre = a + np.sign(turn) * r * np.array([-u[1], u[0]])
            start = np.arctan2(*(a - centre)[::-1])
            k = max(2, int(np.ceil(abs(turn) * r / step)) + 1)
            ang = start + np.linspace(0, turn, k)
            pts.extend(centre + r * np.stack([np.cos(ang), np.sin(ang)], 1))
        pts.append(c[-1])
        dense = [pts[0][None]]
        for p, q in zip(pts[:-1], pts[1:]):
            k = max(1, int(np.ceil(np.linalg.norm(q - p) / step)))
            dense.append(p + (q - p) * np.linspace(0, 1, k + 1)[1:, None])
        self.points = np.concatenate(dense)
        seg = np.linalg.norm(np.diff(self.points, axis=0), axis=1)
        self.arc = np.r_[0.0, np.cumsum(seg)]

    @property
    def length(self) -> float:
        return float(self.arc[-1])

    def at(self, s) -> np.ndarray:
        """(..., 2) points at arc lengths s (clamped to the route)."""
        s = np.clip(np.asarray(s, np.float64), 0, self.length)
        return np.stack([np.interp(s, self.arc, self.points[:, 0]), np.interp(s, self.arc, self.points[:, 1])], -1)

    def tangent(self, s, h: float = 0.05) -> np.ndarray:
        """(..., 2) unit direction of travel at s."""
        s = np.asarray(s, np.float64)
        d = self.at(np.minimum(s + h, self.length)) - self.at(np.maximum(s - h, 0))
        return d / np.linalg.norm(d, axis=-1, keepdims=True).clip(1e-12)


@dataclass
class _Motion:
    """One sequence's draws of a ``WalkStyle``: the eye height, offsets and the phases of its waves."""

    height: float
    offset: float
    pitch: float
    phases: np.ndarray  # (5,) weave, bob, yaw, pitch, roll

    @classmethod
    def draw(cls, style: WalkStyle, rng: np.random.Generator) -> _Motion:
        return cls(rng.uniform(*style.height), rng.uniform(*style.offset) * rng.choice([-1.0, 1.0]),
                   rng.uniform(*style.pitch), rng.uniform(0, 2 * np.pi, 5))


def walk_pose(route: Route, s: float, style: WalkStyle, motion: _Motion) -> np.ndarray:
    """(4, 4) world-to-camera of the walker at arc length s (see the module docstring)."""
    wave = lambda period, k: np.sin(2 * np.pi * s / period + motion.phases[k])
    t = route.tangent(s)
    normal = np.array([-t[1], t[0]])
    xy = route.at(s) + (motion.offset + style.weave * wave(style.weave_period, 0)) * normal
    centre = np.array([xy[0], xy[1], motion.height + style.bob * wave(style.bob_period, 1)])
    ahead = route.at(s + style.look_ahead) - route.at(s)
    heading = ahead if np.linalg.norm(ahead) > 0.2 * style.look_ahead else t
    yaw = np.arctan2(heading[1], heading[0]) + np.deg2rad(style.yaw) * wave(style.yaw_period, 2)
    pitch = np.deg2rad(motion.pitch + style.pitch_amp * wave(style.pitch_period, 3))
    direction = np.array([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), np.sin(pitch)])
    return look_at(centre, centre + direction, roll=np.deg2rad(style.roll) * wave(style.roll_period, 4))


def walk_candidate(world: World, probe: _Probe, route: Route, s: float, style: WalkStyle, motion: _Motion
                   ) -> tuple[np.ndarray, torch.Tensor] | None:
    """The pose (4, 4) and probe depth (h, w) of the walker at arc length s, or None if the view is not
    valid: its centre outside free space, or its depth failing the world's ``min_valid`` (share of pixels
    with a surface), ``min_depth`` (2nd percentile) or ``max_median_depth``."""
    meta = world.meta
    E = walk_pose(route, s, style, motion)
    if not in_free_space(world, -E[:3, :3].T @ E[:3, 3]):
        return None
    d = probe.depth(E)
    valid = d > 0
    if valid.float().mean() < meta["min_valid"]:
        return None
    dv = d[valid]
    if torch.quantile(dv, 0.02) < meta["min_depth"] or dv.median() > meta["max_median_depth"]:
        return None
    return E, d


def in_free_space(world: World, centre: np.ndarray, margin: float = 0.15) -> bool:
    """Whether a camera centre is inside one of ``world.meta["cells"]`` and clear of every obstacle."""
    cells = np.asarray(world.meta["cells"])
    inside = ((centre >= cells[:, 0]) & (centre <= cells[:, 1])).all(1).any()
    return bool(inside) and world.camera_ok(centre, margin)


@dataclass
class Walk:
    """A sampled walk-through.

    Attributes:
        cameras: the N cameras, in walking order.
        arc: (N,) their arc length along the route (m).
        overlap: (N, N) directed probe overlap (row i: share of view i's probe pixels seen in view k; diagonal 1).
        route: the rounded route they walk along.
        targets: (N - 1,) the overlap drawn for each step (view i + 1 overlaps view i by at least this much,
            or by ``WalkStyle.min_overlap`` where even the nearest candidate fell short).
        motion: the sequence's draws of the style (eye height, offset, wave phases).
    """

    cameras: Cameras
    arc: np.ndarray
    overlap: np.ndarray
    route: Route
    targets: np.ndarray
    motion: _Motion


def sample_walk(world: World, renderer: Renderer, n: int, rng: np.random.Generator, cfg: ViewSampling | None = None,
                style: WalkStyle | None = None) -> Walk:
    """N walk-through cameras along ``world.meta["route"]`` (see the module docstring).

    Raises RuntimeError if the route ends before N views (make a longer world) or no candidate within
    ``style.max_step`` is both valid (free space, the world's ``min_valid`` / ``min_depth`` /
    ``max_median_depth``) and overlapping the previous view by ``style.min_overlap``.
    """
    cfg = cfg or ViewSampling()
    style = style or WALK_STYLES[world.family]
    meta = world.meta
    K = _intrinsics(rng, cfg)
    motion = _Motion.draw(style, rng)
    route = Route(meta["route"], style.corner_radius)
    probe = _Probe(renderer, K, cfg)

    def candidate(s: float):
        return walk_candidate(world, probe, route, s, style, motion)

    s = 0.0
    first = candidate(s)
    while first is None and s < min(route.length, 5 * style.max_step):
        s += style.spacing
        first = candidate(s)
    if first is None:
        raise RuntimeError(f"walk: no valid first view in the first {s:.1f} m of the {world.family} route")
    views = [(s, *first)]
    targets = []
    while len(views) < n:
        target = rng.uniform(*style.overlap)
        targets.append(target)
        s0, E0, d0 = views[-1]
        best = nearest = None
        s = s0 + style.min_step
        while s <= min(s0 + style.max_step, route.length) + 1e-9:
            c = candidate(s)
            if c is not None:
                ov = pair_overlap(probe, d0, E0, c[1], c[0])
                if nearest is None:
                    nearest = (ov, s, *c)
                if ov < target:
                    break
                best = (s, *c)
            s += style.spacing
        if best is None and nearest is not None and nearest[0] >= style.min_overlap:
            best = nearest[1:]
        if best is None:
            where = "the route ended" if s >= route.length else "no valid view overlaps the last one"
            raise RuntimeError(f"walk: {where} after {len(views)} of {n} views "
                               f"({s0:.1f} of {route.length:.1f} m of the {world.family} route)")
        views.append(best)
    ext = torch.tensor(np.stack([E for _, E, _ in views]), dtype=torch.float32)
    intr = torch.tensor(K, dtype=torch.float32).expand(n, 3, 3).clone()
    depths = [d for _, _, d in views]
    overlap = np.eye(n)
    for i in range(n):
        for k in range(n):
            if i != k:
                overlap[i, k] = probe.overlap(depths[i], views[i][1], depths[k], views[k][1])
    return Walk(Cameras(ext, intr, cfg.width, cfg.height), np.array([v[0] for v in views]), overlap, route,
                np.array(targets), motion)


def pair_overlap(probe: _Probe, d_a: torch.Tensor, E_a: np.ndarray, d_b: torch.Tensor, E_b: np.ndarray) -> float:
    """Mean of the two directed probe overlaps of two views."""
    return 0.5 * (probe.overlap(d_a, E_a, d_b, E_b) + probe.overlap(d_b, E_b, d_a, E_a))


def overlap_stats(overlap: np.ndarray, far: int = 15, little: float = 0.05) -> dict[str, float | int | None]:
    """Summary of a walk's (N, N) directed overlap; a pair's overlap is the mean of its two directions.

    Keys: ``consecutive_median`` / ``consecutive_min`` (pairs one step apart), ``far_pairs`` (pairs ``far``
    or more steps apart), ``far_share_below`` (share of those with overlap below ``little``; None if none),
    ``far_max``.
    """
    sym = (overlap + overlap.T) / 2
    n = len(sym)
    cons = np.diag(sym, 1)
    i, k = np.triu_indices(n, far)
    farv = sym[i, k]
    return {"views": n, "consecutive_median": float(np.median(cons)) if n > 1 else None,
            "consecutive_min": float(cons.min()) if n > 1 else None, "far_pairs": len(farv),
            "far_share_below": float((farv < little).mean()) if len(farv) else None,
            "far_max": float(farv.max()) if len(farv) else None}
