"""Procedural solid textures, evaluated at 3D hit points (no UVs, so every view sees the same surface).

Each material is a small dataclass; ``albedo(material, points, normals)`` returns linear RGB in [0, 1].
Patterns are built from integer-hash value noise (no periodic lattice, so no repeated texture that a
matcher could confuse) and a few structured layouts: stripes, tiles, bricks, planks, wood rings.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

KINDS = ("plain", "noise", "stripes", "tiles", "bricks", "wood", "stone", "marble", "fabric", "books",
         "emissive", "glass")


@dataclass
class Material:
    """One surface appearance.

    Attributes:
        kind: one of ``KINDS``.
        color: (3,) base linear RGB.
        color2: (3,) second colour (stripes, grout, grain, veins).
        scale: pattern size in metres (tile size, stripe period, ring spacing, noise feature size).
        contrast: how strongly the pattern modulates the base colour (0 is flat).
        seed: decorrelates the noise of materials of the same kind.
        specular: Blinn-Phong strength (0 for matte).
        emission: added radiance for lamps and windows (linear RGB gain on ``color``).
    """

    kind: str
    color: np.ndarray
    color2: np.ndarray = field(default_factory=lambda: np.zeros(3, np.float32))
    scale: float = 0.2
    contrast: float = 0.5
    seed: int = 0
    specular: float = 0.0
    emission: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"unknown material kind {self.kind!r}; expected one of {KINDS}")
        self.color = np.asarray(self.color, np.float32)
        self.color2 = np.asarray(self.color2, np.float32)


_A, _B, _C, _M = np.uint32(73856093), np.uint32(19349663), np.uint32(83492791), np.uint32(1274126177)


def _finalize(h: np.ndarray) -> np.ndarray:
    """Avalanche a uint32 hash and map it to float32 in [0, 1]."""
    h = h ^ (h >> np.uint32(13))
    h = h * _M
    h = h ^ (h >> np.uint32(16))
    return (h & np.uint32(0xFFFFFF)).astype(np.float32) * np.float32(1.0 / 0xFFFFFF)


def _hash(ix: np.ndarray, iy: np.ndarray, iz: np.ndarray, seed: int) -> np.ndarray:
    """Integer lattice coordinates (int arrays) -> float32 in [0, 1)."""
    s = np.uint32((seed * 2654435761) & 0xFFFFFFFF)
    return _finalize((ix.astype(np.uint32) * _A) ^ (iy.astype(np.uint32) * _B) ^ (iz.astype(np.uint32) * _C) ^ s)


def value_noise(p: np.ndarray, seed: int = 0) -> np.ndarray:
    """Smooth value noise in [0, 1] at points (M, 3) (lattice spacing 1)."""
    f = np.floor(p)
    t = (p - f).astype(np.float32)
    t = t * t * (3 - 2 * t)
    i = f.astype(np.int64).astype(np.uint32)
    s = np.uint32((seed * 2654435761) & 0xFFFFFFFF)
    x0 = i[:, 0] * _A
    x1 = x0 + _A
    y0 = i[:, 1] * _B
    y1 = y0 + _B
    z0 = (i[:, 2] * _C) ^ s
    z1 = ((i[:, 2] + np.uint32(1)) * _C) ^ s
    tx, ty, tz = t[:, 0], t[:, 1], t[:, 2]

    def lerp(a, b, w):
        return a + (b - a) * w

    out = []
    for z in (z0, z1):
        a = lerp(_finalize(x0 ^ y0 ^ z), _finalize(x1 ^ y0 ^ z), tx)
        b = lerp(_finalize(x0 ^ y1 ^ z), _finalize(x1 ^ y1 ^ z), tx)
        out.append(lerp(a, b, ty))
    return lerp(out[0], out[1], tz)


_ROTS = np.linalg.qr(np.random.default_rng(1234).normal(size=(8, 3, 3)))[0].astype(np.float32)


def fbm(p: np.ndarray, octaves: int = 4, seed: int = 0, gain: float = 0.5, footprint: np.ndarray | None = None
        ) -> np.ndarray:
    """Fractal value noise in about [0, 1] at points (M, 3); octave k has frequency 2^k, rotated.

    ``footprint`` (M,) is the pixel size in the units of ``p``: octaves finer than about two pixels
    fade to their mean (anti-aliasing at a distance).
    """
    total = np.zeros(p.shape[0], np.float32)
    amp, norm = 1.0, 0.0
    for k in range(octaves):
        q = np.einsum("ij,jk->ik", p, _ROTS[k % len(_ROTS)] * np.float32(2.0 ** k))  # numpy's (M,3)@(3,3) is slow
        v = value_noise(q, seed + 17 * k)
        if footprint is not None:
            w = np.clip(1.5 - 2.0 * footprint * (2.0 ** k), 0, 1)
            v = 0.5 + w * (v - 0.5)
        total += amp * v
        norm += amp
        amp *= gain
    return total / norm


def _fade(out: np.ndarray, footprint: np.ndarray | None, period: float) -> np.ndarray:
    """Blend a pattern (M, 3) towards its mean colour where a pixel covers more than ~half a period."""
    if footprint is None:
        return out
    w = np.clip(2.5 * footprint / period - 0.5, 0, 1)[:, None]
    return out * (1 - w) + out.mean(0, keepdims=True) * w


def _plane_coords(p: np.ndarray, n: np.ndarray) -> np.ndarray:
    """(M, 2) in-plane coordinates of points on surfaces with normals n (triplanar by dominant axis)."""
    axis = np.abs(n).argmax(1)
    a = np.where(axis == 0, p[:, 1], p[:, 0])
    b = np.where(axis == 2, p[:, 1], p[:, 2])
    return np.stack([a, b], 1)


def _mix(c1: np.ndarray, c2: np.ndarray, t: np.ndarray) -> np.ndarray:
    return c1[None] * (1 - t[:, None]) + c2[None] * t[:, None]


def albedo(m: Material, p: np.ndarray, n: np.ndarray, footprint: np.ndarray | None = None) -> np.ndarray:
    """Linear RGB albedo (M, 3) of material ``m`` at points p (M, 3) with unit normals n (M, 3).

    ``footprint`` (M,): the size of a pixel on the surface in metres (None: no anti-aliasing).
    """
    p = p.astype(np.float32)
    s = max(m.scale, 1e-3)
    c = m.contrast
    fp = footprint

    def F(size: float, octaves: int, seed: int, offset: float = 0.0) -> np.ndarray:
        return fbm(p / size + offset, octaves, seed, footprint=None if fp is None else fp / size)

    grime = F(4 * s, 2, m.seed + 5, 3.1)  # large-scale variation on every material
    if m.kind in ("plain", "emissive", "glass"):
        out = m.color[None] * (1 + c * (F(s, 3, m.seed) - 0.5))[:, None]
    elif m.kind == "noise":
        out = _mix(m.color, m.color2, np.clip((F(s, 5, m.seed) - 0.5) * 2.5 * c + 0.5, 0, 1))
    elif m.kind == "stripes":
        uv = _plane_coords(p, n)
        phase = uv[:, 0] / s + 0.3 * F(0.5 * s, 2, m.seed)
        band = (np.sin(2 * np.pi * phase) > 0.2).astype(np.float32)
        thin = _fade(((np.abs(np.sin(np.pi * phase * 4)) < 0.12).astype(np.float32))[:, None], fp, 0.1 * s)[:, 0]
        out = _fade(_mix(m.color, m.color2, np.clip(band * c + thin * 0.3, 0, 1)), fp, s)
        out *= (0.93 + 0.14 * F(0.1 * s, 3, m.seed + 1))[:, None]
    elif m.kind in ("tiles", "bricks", "books"):
        uv = _plane_coords(p, n)
        if m.kind == "bricks":
            size = np.array([s, 0.45 * s], np.float32)
            cell = uv / size
            cell[:, 0] += 0.5 * (np.floor(cell[:, 1]) % 2)
        elif m.kind == "books":
            size = np.array([0.25 * s, 10 * s], np.float32)
            cell = uv / size
        else:
            size = np.array([s, s], np.float32)
            cell = uv / s
        idx = np.floor(cell)
        frac = cell - idx
        grout_w = 0.04 if m.kind != "books" else 0.06
        grout = ((frac < grout_w) | (frac > 1 - grout_w)).any(1).astype(np.float32)
        ii = idx.astype(np.int64)
        r = _hash(ii[:, 0], ii[:, 1], np.zeros_like(ii[:, 0]), m.seed)
        if m.kind == "books":
            hues = np.stack([_hash(ii[:, 0], ii[:, 1], np.full_like(ii[:, 0], k), m.seed + 3) for k in range(3)], 1)
            tile = 0.15 + 0.6 * hues
        else:
            tile = m.color[None] * (1 + c * (r - 0.5))[:, None]
        tile = _fade(tile * (0.85 + 0.3 * F(0.15 * s, 4, m.seed + 2))[:, None], fp, float(size.min()))
        g = _fade(grout[:, None], fp, 2 * grout_w * float(size.min()))
        out = g * m.color2[None] * (0.8 + 0.4 * F(0.025, 2, m.seed))[:, None] + (1 - g) * tile
    elif m.kind == "wood":  # planks of width ~2.2 scale with grain along them
        uv = _plane_coords(p, n)
        pw, pl = 2.2 * s, 14 * s
        row = np.floor(uv[:, 1] / pw)
        ri = row.astype(np.int64)
        zero = np.zeros_like(ri)
        along = uv[:, 0] + 3 * pl * _hash(ri, zero, zero, m.seed)
        col = np.floor(along / pl)
        pid = _hash(ri, col.astype(np.int64), zero, m.seed + 1)
        across = uv[:, 1] / pw - row
        phase = across * 5 + 2.5 * F(3 * s, 3, m.seed) + 10 * pid
        rings = _fade((0.5 + 0.5 * np.sin(2 * np.pi * phase))[:, None], fp, pw / 5)[:, 0]
        fine = F(0.15 * s, 2, m.seed + 2)
        t = np.clip(c * rings ** 2 + 0.35 * (fine - 0.5) + 0.3 * (pid - 0.5), 0, 1)
        out = _mix(m.color, m.color2, t)
        seam = ((across < 0.025) | (along / pl - col < 0.006)).astype(np.float32)
        out *= 1 - 0.45 * _fade(seam[:, None], fp, 0.05 * pw)
    elif m.kind == "stone":
        t1 = F(s, 5, m.seed)
        ridged = 1 - np.abs(2 * F(2 * s, 4, m.seed + 9) - 1)
        t = np.clip(0.6 * t1 + 0.6 * ridged ** 4, 0, 1)
        out = _mix(m.color, m.color2, np.clip((t - 0.3) * 1.6 * c + 0.2, 0, 1))
        out *= (0.85 + 0.3 * F(0.08 * s, 2, m.seed + 4))[:, None]
    elif m.kind == "marble":
        turb = F(s, 5, m.seed)
        v = 0.5 + 0.5 * np.sin((p[:, 0] + p[:, 1] * 0.7 + p[:, 2] * 0.3) / s * 2 + 8 * turb)
        out = _mix(m.color, m.color2, np.clip(v ** 3 * c * 1.5, 0, 1))
    elif m.kind == "fabric":
        uv = _plane_coords(p, n) / (0.02 * s)
        weave = _fade((0.5 + 0.25 * (np.sin(uv[:, 0] * np.pi) * np.sin(uv[:, 1] * np.pi)))[:, None], fp, 0.04 * s)
        out = _mix(m.color, m.color2, np.clip(c * (F(s, 4, m.seed) - 0.3) * 1.5, 0, 1)) * (0.85 + 0.3 * weave)
    else:  # unreachable: kinds are checked in Material
        raise ValueError(m.kind)
    out = out * (0.88 + 0.24 * grime)[:, None]
    return np.clip(out, 0, 1).astype(np.float32)
