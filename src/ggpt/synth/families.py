"""Procedural scene families: ``indoor`` rooms, ``outdoor`` streets and courtyards, single ``object``s.

``make_world(family, seed)`` is deterministic in its seed. Indoor is the training family (rooms of 3 to
10 m with recesses, furniture, composite objects and clutter, textured and plain surfaces); outdoor
(facades, courtyards, streets, 5 to 40 m deep) is cross-domain; object (one smooth, weakly textured
body-like or organic shape of 0.5 to 2 m) is out-of-domain; ring (one compact object textured all
around, 0.3 to 1 m, on a dark backdrop) is shot from a camera ring (``views.sample_ring``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ggpt.synth.texture import Material
from ggpt.synth.world import Builder, Light, World, rot_z

FAMILIES = ("indoor", "outdoor", "object", "ring")


def make_world(family: str, seed: int) -> World:
    """The world of one sequence."""
    makers = {"indoor": indoor_world, "outdoor": outdoor_world, "object": object_world, "ring": ring_world}
    if family not in makers:
        raise ValueError(f"unknown scene family {family!r}; expected one of {FAMILIES}")
    return makers[family](np.random.default_rng(seed))


# ----------------------------------------------------------------------------------------------- palettes

def _jitter(rng, c, amount=0.08) -> np.ndarray:
    return np.clip(np.asarray(c, np.float32) * np.exp(rng.normal(0, amount, 3)), 0, 1).astype(np.float32)


WALL_PAINT = [(0.85, 0.83, 0.78), (0.80, 0.80, 0.80), (0.82, 0.76, 0.66), (0.70, 0.76, 0.80), (0.78, 0.82, 0.72),
              (0.88, 0.86, 0.84), (0.75, 0.70, 0.68)]
WOOD = [((0.45, 0.28, 0.15), (0.25, 0.14, 0.07)), ((0.62, 0.45, 0.28), (0.40, 0.26, 0.14)),
        ((0.72, 0.58, 0.40), (0.52, 0.38, 0.22)), ((0.30, 0.18, 0.10), (0.15, 0.08, 0.04))]
FABRIC = [(0.25, 0.30, 0.45), (0.55, 0.20, 0.18), (0.35, 0.45, 0.30), (0.55, 0.52, 0.48), (0.20, 0.20, 0.22),
          (0.65, 0.55, 0.35), (0.45, 0.35, 0.50)]
VIVID = [(0.80, 0.20, 0.15), (0.15, 0.45, 0.75), (0.90, 0.75, 0.15), (0.20, 0.60, 0.30), (0.85, 0.45, 0.10),
         (0.55, 0.25, 0.60), (0.90, 0.90, 0.88), (0.12, 0.12, 0.12)]


def _wood(rng, b: Builder, scale=None) -> int:
    c1, c2 = WOOD[rng.integers(len(WOOD))]
    return b.material(Material("wood", _jitter(rng, c1), _jitter(rng, c2), scale or rng.uniform(0.04, 0.1),
                               rng.uniform(0.5, 0.9), int(rng.integers(1 << 30)), specular=rng.uniform(0, 0.15)))


def _fabric(rng, b: Builder) -> int:
    c = _jitter(rng, FABRIC[rng.integers(len(FABRIC))])
    return b.material(Material("fabric", c, _jitter(rng, c * 0.7), rng.uniform(0.1, 0.4), rng.uniform(0.2, 0.6),
                               int(rng.integers(1 << 30))))


def _plain(rng, b: Builder, color=None, contrast=None, specular=0.0) -> int:
    c = _jitter(rng, color if color is not None else VIVID[rng.integers(len(VIVID))])
    return b.material(Material("plain", c, c, rng.uniform(0.3, 1.0), contrast if contrast is not None else
                               rng.uniform(0.02, 0.08), int(rng.integers(1 << 30)), specular=specular))


def _textured(rng, b: Builder) -> int:
    """A strongly textured decorative surface (posters, rugs, boxes, cushions)."""
    kind = ["noise", "marble", "stripes", "tiles", "stone", "books"][rng.integers(6)]
    c1 = _jitter(rng, VIVID[rng.integers(len(VIVID))])
    c2 = _jitter(rng, VIVID[rng.integers(len(VIVID))])
    return b.material(Material(kind, c1, c2, rng.uniform(0.03, 0.2), rng.uniform(0.6, 1.0), int(rng.integers(1 << 30))))


# ----------------------------------------------------------------------------------------------- indoor

def _wall(b: Builder, origin, along, inward, length, height, mat, openings) -> None:
    """A wall rectangle with rectangular recesses (niches, windows, doors) that go behind it.

    ``openings``: list of (s0, s1, h0, h1, depth, back_material) in wall coordinates (s along the wall).
    A ``back_material`` of None leaves the recess open at the back (a passage into the next room); a
    ``depth`` of 0 draws no sides (the room on the other side of the passage draws them).
    """
    o, a, nrm = (np.asarray(x, np.float64) for x in (origin, along, inward))
    z = np.array([0.0, 0.0, 1.0])

    def P(s, h, e=0.0):
        return o + s * a + h * z - e * nrm

    def rect(s0, s1, h0, h1, m, e=0.0):
        if s1 - s0 > 1e-6 and h1 - h0 > 1e-6:
            b.add_quad(P(s0, h0, e), (s1 - s0) * a, (h1 - h0) * z, m)

    prev = 0.0
    for s0, s1, h0, h1, depth, back in sorted(openings):
        rect(prev, s0, 0, height, mat)
        rect(s0, s1, 0, h0, mat)
        rect(s0, s1, h1, height, mat)
        if back is not None:
            rect(s0, s1, h0, h1, back, depth)
        if depth > 0:
            for s in (s0, s1):
                b.add_quad(P(s, h0), -depth * nrm, (h1 - h0) * z, mat)
            for h in (h0, h1):
                b.add_quad(P(s0, h), -depth * nrm, (s1 - s0) * a, mat)
        prev = s1
    rect(prev, length, 0, height, mat)


def _plan_openings(rng, length, height, b: Builder, lights: list, frame) -> list:
    """0 to 2 recesses on a wall; windows glow and light the room."""
    o, a, nrm = frame
    out = []
    for _ in range(int(rng.integers(0, 3))):
        kind = rng.choice(["niche", "window", "door"], p=[0.4, 0.4, 0.2])
        if kind == "window" and len(lights) >= 2:
            kind = "niche"
        w = rng.uniform(0.6, 1.6) if kind != "door" else rng.uniform(0.8, 1.0)
        if length - w < 0.6:
            continue
        s0 = rng.uniform(0.3, length - w - 0.3)
        if any(s0 < e1 + 0.2 and s0 + w > e0 - 0.2 for e0, e1, *_ in out):
            continue
        if kind == "door":
            h0, h1, depth = 0.0, rng.uniform(2.0, min(2.2, height - 0.2)), rng.uniform(0.08, 0.2)
            back = _wood(rng, b)
        elif kind == "window":
            h0 = rng.uniform(0.7, 1.0)
            h1 = min(height - 0.25, h0 + rng.uniform(0.9, 1.5))
            depth = rng.uniform(0.15, 0.35)
            back = b.material(Material("glass", _jitter(rng, (0.85, 0.9, 1.0), 0.05), scale=0.5, contrast=0.15,
                                       seed=int(rng.integers(1 << 30)), emission=rng.uniform(2.5, 5.0)))
            mid = o + (s0 + w / 2) * a + (h0 + h1) / 2 * np.array([0, 0, 1.0]) + 0.6 * nrm
            lights.append(Light(color=np.array([0.9, 0.95, 1.05]) * rng.uniform(0.6, 1.1), position=mid,
                                falloff=2.5))
        else:
            h0 = rng.uniform(0.4, 1.2)
            h1 = min(height - 0.2, h0 + rng.uniform(0.4, 1.2))
            depth = rng.uniform(0.2, 0.5)
            back = _plain(rng, b, WALL_PAINT[rng.integers(len(WALL_PAINT))], 0.04)
        out.append((s0, s0 + w, h0, h1, depth, back))
    return out


def _footprint(center, size, yaw) -> np.ndarray:
    R = rot_z(yaw)[:2, :2]
    corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * np.asarray(size[:2]) / 2
    xy = corners @ R.T + np.asarray(center[:2])
    return np.stack([xy.min(0), xy.max(0)])


class _Floor:
    """2D occupancy of placed furniture (axis-aligned footprints)."""

    def __init__(self, W, D):
        self.W, self.D = W, D
        self.boxes: list[np.ndarray] = []

    def free(self, fp, gap=0.1) -> bool:
        if (fp[0] < 0.02).any() or fp[1, 0] > self.W - 0.02 or fp[1, 1] > self.D - 0.02:
            return False
        return all((fp[1] + gap < q[0]).any() or (q[1] + gap < fp[0]).any() for q in self.boxes)

    def take(self, fp) -> None:
        self.boxes.append(fp)


def _local(center, yaw, offset) -> np.ndarray:
    return np.asarray(center, np.float64) + rot_z(yaw) @ np.asarray(offset, np.float64)


def _clutter(rng, b: Builder, surface_center, surface_size, yaw, z, count) -> None:
    """Small objects (5 to 30 cm) on a surface: boxes, cups, bottles, balls, book stacks."""
    for _ in range(count):
        off = np.array([rng.uniform(-0.42, 0.42) * surface_size[0], rng.uniform(-0.42, 0.42) * surface_size[1], 0])
        base = _local(surface_center, yaw, off)
        base[2] = z
        kind = rng.integers(5)
        if kind == 0:
            s = rng.uniform(0.06, 0.3, 3)
            b.add_box(base + [0, 0, s[2] / 2], s, _textured(rng, b), yaw + rng.uniform(-0.5, 0.5))
        elif kind == 1:
            r, h = rng.uniform(0.03, 0.06), rng.uniform(0.08, 0.14)
            b.add_cylinder(base, r, h, _plain(rng, b, specular=0.3, contrast=0.05), sections=16)
        elif kind == 2:
            r, h = rng.uniform(0.03, 0.05), rng.uniform(0.2, 0.32)
            b.add_cylinder(base, r, h, _plain(rng, b, specular=0.4), sections=16)
            b.add_cylinder(base + [0, 0, h], r * 0.4, 0.06, _plain(rng, b), sections=12)
        elif kind == 3:
            r = rng.uniform(0.05, 0.14)
            b.add_ellipsoid(base + [0, 0, r], [r, r, r], _textured(rng, b), subdivisions=2)
        else:
            zz = base[2]
            for _k in range(int(rng.integers(2, 6))):
                s = np.array([rng.uniform(0.15, 0.3), rng.uniform(0.2, 0.3), rng.uniform(0.02, 0.05)])
                b.add_box([base[0], base[1], zz + s[2] / 2], s, _textured(rng, b), yaw + rng.uniform(-0.3, 0.3))
                zz += s[2]


def _table(rng, b, floor: _Floor, center, yaw) -> bool:
    size = np.array([rng.uniform(0.8, 1.8), rng.uniform(0.6, 1.0), rng.uniform(0.7, 0.78)])
    fp = _footprint(center, size + [0.9, 0.9, 0], yaw)
    if not floor.free(fp):
        return False
    floor.take(fp)
    wood = _wood(rng, b)
    top = 0.04
    b.add_box(_local(center, yaw, [0, 0, size[2] - top / 2]), [size[0], size[1], top], wood, yaw)
    for sx in (-1, 1):
        for sy in (-1, 1):
            leg = _local(center, yaw, [sx * (size[0] / 2 - 0.06), sy * (size[1] / 2 - 0.06), (size[2] - top) / 2])
            b.add_box(leg, [0.05, 0.05, size[2] - top], wood, yaw)
    _clutter(rng, b, center, size, yaw, size[2], int(rng.integers(2, 7)))
    for side in (-1, 1):  # chairs
        if rng.random() < 0.7:
            _chair(rng, b, _local(center, yaw, [rng.uniform(-0.3, 0.3) * size[0], side * (size[1] / 2 + 0.3), 0]),
                   yaw + (np.pi / 2 if side > 0 else -np.pi / 2) + np.pi / 2 + rng.uniform(-0.3, 0.3))
    return True


def _chair(rng, b, base, yaw) -> None:
    mat = _wood(rng, b) if rng.random() < 0.5 else _plain(rng, b, specular=0.2)
    seat_h, s = rng.uniform(0.42, 0.48), rng.uniform(0.4, 0.5)
    b.add_box(_local(base, yaw, [0, 0, seat_h]), [s, s, 0.04], mat, yaw)
    for sx in (-1, 1):
        for sy in (-1, 1):
            b.add_box(_local(base, yaw, [sx * (s / 2 - 0.03), sy * (s / 2 - 0.03), seat_h / 2]),
                      [0.035, 0.035, seat_h], mat, yaw)
    b.add_box(_local(base, yaw, [-s / 2 + 0.02, 0, seat_h + 0.25]), [0.03, s, 0.45], mat, yaw)


def _against_wall(rng, b, floor: _Floor, W, D, depth, width, kind_fn) -> bool:
    side = rng.integers(4)
    if side in (0, 1):
        y = depth / 2 + 0.02 if side == 0 else D - depth / 2 - 0.02
        x = rng.uniform(width / 2 + 0.05, max(width / 2 + 0.06, W - width / 2 - 0.05))
        yaw = np.pi / 2 if side == 0 else -np.pi / 2
    else:
        x = depth / 2 + 0.02 if side == 2 else W - depth / 2 - 0.02
        y = rng.uniform(width / 2 + 0.05, max(width / 2 + 0.06, D - width / 2 - 0.05))
        yaw = 0.0 if side == 2 else np.pi
    # local +x points into the room, local y runs along the wall
    fp = _footprint([x, y], [depth, width], yaw)
    if not floor.free(fp, gap=0.05):
        return False
    floor.take(fp)
    kind_fn(rng, b, np.array([x, y, 0.0]), yaw, depth, width)
    return True


def _shelf(rng, b, base, yaw, depth, width) -> None:
    h = rng.uniform(1.2, 2.1)
    wood = _wood(rng, b)
    for sy in (-1, 1):
        b.add_box(_local(base, yaw, [0, sy * (width / 2 - 0.01), h / 2]), [depth, 0.02, h], wood, yaw)
    b.add_box(_local(base, yaw, [-depth / 2 + 0.01, 0, h / 2]), [0.02, width, h], wood, yaw)
    n_levels = int(rng.integers(3, 6))
    for k in range(n_levels + 1):
        z = 0.05 + k * (h - 0.07) / n_levels
        b.add_box(_local(base, yaw, [0, 0, z]), [depth, width - 0.04, 0.02], wood, yaw)
        if k == n_levels:
            break
        y = -width / 2 + 0.04
        while y < width / 2 - 0.08:  # books and boxes
            if rng.random() < 0.2:
                y += rng.uniform(0.05, 0.25)
                continue
            t = rng.uniform(0.02, 0.06)
            hb = rng.uniform(0.15, min(0.3, (h - 0.07) / n_levels - 0.03))
            mat = _plain(rng, b, contrast=0.15) if rng.random() < 0.6 else _textured(rng, b)
            db = depth * rng.uniform(0.6, 0.9)
            b.add_box(_local(base, yaw, [-depth / 2 + db / 2 + 0.02, y + t / 2, z + 0.01 + hb / 2]), [db, t, hb], mat,
                      yaw + rng.uniform(-0.05, 0.05), obstacle=False)
            y += t + 0.003


def _cabinet(rng, b, base, yaw, depth, width) -> None:
    h = rng.uniform(0.6, 1.1)
    body = _wood(rng, b) if rng.random() < 0.6 else _plain(rng, b, WALL_PAINT[rng.integers(len(WALL_PAINT))], 0.05, 0.2)
    b.add_box(_local(base, yaw, [0, 0, h / 2]), [depth, width, h], body, yaw)
    rows = int(rng.integers(2, 5))
    handle = _plain(rng, b, (0.7, 0.7, 0.72), 0.02, 0.8)
    for k in range(rows):
        z = (k + 0.5) * h / rows
        b.add_box(_local(base, yaw, [depth / 2 + 0.01, 0, z]), [0.02, width - 0.06, h / rows - 0.03], body, yaw,
                  obstacle=False)
        b.add_box(_local(base, yaw, [depth / 2 + 0.03, 0, z]), [0.02, 0.12, 0.02], handle, yaw, obstacle=False)
    _clutter(rng, b, base, [depth, width], yaw, h, int(rng.integers(0, 4)))


def _sofa(rng, b, base, yaw, depth, width) -> None:
    cloth = _fabric(rng, b)
    seat = rng.uniform(0.38, 0.45)
    b.add_box(_local(base, yaw, [0, 0, seat / 2]), [depth, width, seat], cloth, yaw)
    b.add_box(_local(base, yaw, [-depth / 2 + 0.1, 0, seat + 0.22]), [0.2, width, 0.44], cloth, yaw)
    for sy in (-1, 1):
        b.add_box(_local(base, yaw, [0, sy * (width / 2 - 0.08), seat + 0.12]), [depth, 0.16, 0.24], cloth, yaw)
    for k in range(int(rng.integers(1, 4))):  # cushions
        y = rng.uniform(-width / 2 + 0.3, width / 2 - 0.3)
        b.add_box(_local(base, yaw, [-depth / 2 + 0.3, y, seat + 0.2]), [0.12, 0.4, 0.4], _textured(rng, b),
                  yaw + rng.uniform(-0.2, 0.2), obstacle=False)


def _bed(rng, b, base, yaw, depth, width) -> None:
    frame = _wood(rng, b)
    b.add_box(_local(base, yaw, [0, 0, 0.18]), [depth, width, 0.36], frame, yaw)
    b.add_box(_local(base, yaw, [0.02, 0, 0.45]), [depth - 0.06, width - 0.06, 0.18], _fabric(rng, b), yaw)
    b.add_box(_local(base, yaw, [-depth / 2 + 0.03, 0, 0.6]), [0.06, width, 1.2], frame, yaw)
    for sy in (-1, 1):
        b.add_box(_local(base, yaw, [-depth / 2 + 0.3, sy * width / 4, 0.6]), [0.35, width / 2 - 0.15, 0.14],
                  _textured(rng, b), yaw, obstacle=False)


def _desk_with_monitor(rng, b, base, yaw, depth, width) -> None:
    wood = _wood(rng, b)
    h = 0.74
    b.add_box(_local(base, yaw, [0, 0, h - 0.02]), [depth, width, 0.04], wood, yaw)
    for sy in (-1, 1):
        b.add_box(_local(base, yaw, [0, sy * (width / 2 - 0.02), (h - 0.04) / 2]), [depth, 0.04, h - 0.04], wood, yaw)
    dark = _plain(rng, b, (0.08, 0.08, 0.09), 0.02, 0.5)
    b.add_box(_local(base, yaw, [-depth / 4, 0, h + 0.22]), [0.03, 0.55, 0.33], dark, yaw)
    b.add_box(_local(base, yaw, [-depth / 4, 0, h + 0.05]), [0.12, 0.05, 0.1], dark, yaw)
    b.add_box(_local(base, yaw, [0.1, 0, h + 0.012]), [0.15, 0.42, 0.02], _plain(rng, b, (0.2, 0.2, 0.22)), yaw)
    _clutter(rng, b, base, [depth, width], yaw, h, int(rng.integers(1, 4)))


def _floor_item(rng, b, floor: _Floor, W, D) -> None:
    """Medium clutter on the floor: cardboard boxes, bins, plants, lamps, stacked boxes."""
    kind = rng.integers(4)
    c = np.array([rng.uniform(0.4, W - 0.4), rng.uniform(0.4, D - 0.4), 0.0])
    r = rng.uniform(0.15, 0.35)
    fp = np.stack([c[:2] - r, c[:2] + r])
    if not floor.free(fp, gap=0.05):
        return
    floor.take(fp)
    if kind == 0:
        z = 0.0
        for _ in range(int(rng.integers(1, 4))):
            s = np.array([rng.uniform(0.25, 0.6), rng.uniform(0.25, 0.6), rng.uniform(0.2, 0.45)]) * (r / 0.35 + 0.3)
            mat = b.material(Material("noise", _jitter(rng, (0.62, 0.48, 0.32)), _jitter(rng, (0.5, 0.38, 0.25)),
                                      0.05, 0.5, int(rng.integers(1 << 30))))
            b.add_box(c + [0, 0, z + s[2] / 2], s, mat, rng.uniform(0, np.pi))
            z += s[2]
    elif kind == 1:
        b.add_cylinder(c, r * 0.7, rng.uniform(0.3, 0.5), _plain(rng, b, specular=0.3))
    elif kind == 2:  # plant
        h = rng.uniform(0.25, 0.4)
        b.add_cylinder(c, r * 0.6, h, _plain(rng, b, (0.6, 0.35, 0.25), 0.1))
        leaves = b.material(Material("noise", _jitter(rng, (0.15, 0.4, 0.12)), _jitter(rng, (0.3, 0.55, 0.2)), 0.03,
                                     1.0, int(rng.integers(1 << 30))))
        for _ in range(int(rng.integers(2, 5))):
            rr = rng.uniform(0.15, 0.35)
            b.add_ellipsoid(c + [rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), h + rr + rng.uniform(0, 0.4)],
                            [rr, rr, rr * 1.2], leaves, subdivisions=3, bumps=0.35, seed=int(rng.integers(1000)))
    else:  # floor lamp
        metal = _plain(rng, b, (0.3, 0.3, 0.3), 0.02, 0.6)
        h = rng.uniform(1.3, 1.7)
        b.add_cylinder(c, 0.15, 0.03, metal)
        b.add_cylinder(c, 0.015, h, metal, sections=8)
        shade = b.material(Material("fabric", _jitter(rng, (0.95, 0.9, 0.8)), _jitter(rng, (0.9, 0.85, 0.7)), 0.2,
                                    0.2, int(rng.integers(1 << 30)), emission=0.8))
        b.add_cylinder(c + [0, 0, h], 0.18, 0.25, shade)


@dataclass
class Doorway:
    """A passage through one wall of a room, from the floor up to ``height``.

    Attributes:
        wall: 0 the wall y = 0, 1 y = D, 2 x = 0, 3 x = W (room coordinates, floor corner at the origin).
        s0, s1: where it starts and ends along the wall, in the wall's own coordinate: x for wall 0, W - x for
            wall 1, D - y for wall 2, y for wall 3.
        height: its top (m).
        depth: the wall thickness its sides span (0: no sides; the room on the other side draws them).
    """

    wall: int
    s0: float
    s1: float
    height: float
    depth: float = 0.0


@dataclass
class RoomPlan:
    """What a room of a larger world must respect.

    Attributes:
        size: (W, D) floor size (m), replacing the drawn one.
        doorways: passages through its walls; a wall with a doorway gets no other recess and no picture
            across it.
        keep_free: (2, 2) floor boxes (min xy, max xy) no furniture may take (the walking route).
        plain_walls: walls (numbered as ``Doorway.wall``) with no recess, niche or window: another room is
            right behind them.
    """

    size: tuple[float, float]
    doorways: tuple[Doorway, ...] = ()
    keep_free: tuple[np.ndarray, ...] = ()
    plain_walls: tuple[int, ...] = ()


@dataclass
class Room:
    """A furnished room, built in its own coordinates (floor corner at the origin, z up).

    Attributes:
        builder: its geometry and materials (add it to a larger world with ``Builder.merge``).
        size: (W, D, H) in metres.
        lights: its lights.
        ambient: (3,) ambient radiance.
        anchors: (A, 3) points worth looking at (furniture).
    """

    builder: Builder
    size: tuple[float, float, float]
    lights: list[Light] = field(default_factory=list)
    ambient: np.ndarray = field(default_factory=lambda: np.zeros(3))
    anchors: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))


def indoor_world(rng: np.random.Generator) -> World:
    """A room of 3 to 10 m with recesses, furniture, composite objects and clutter."""
    room = indoor_room(rng)
    W, D, H = room.size
    margin = 0.3
    return room.builder.build(lights=room.lights, ambient=room.ambient, background=np.zeros(3, np.float32), sky=False,
                              free_box=np.array([[margin, margin, 0.6], [W - margin, D - margin, H - 0.4]], np.float32),
                              family="indoor", anchors=room.anchors.astype(np.float32),
                              meta={"size": (W, D, H), "height": (0.9, 1.9), "step": rng.uniform(0.3, 1.2),
                                    "min_depth": 0.35, "min_valid": 0.97, "max_median_depth": 12.0})


def indoor_room(rng: np.random.Generator, plan: RoomPlan | None = None) -> Room:
    """The furnished room of ``indoor_world``; a ``plan`` fixes its size and adds doorways and free floor.

    Without a plan the random draws are those of ``indoor_world`` (the benchmark worlds stay as they were);
    with one the same draws are made and the size is replaced afterwards.
    """
    b = Builder()
    W = rng.uniform(3.0, 10.0)
    D = rng.uniform(3.0, min(10.0, max(3.5, W * 1.5)))
    H = rng.uniform(2.4, 3.2)
    if plan is not None:
        W, D = plan.size
    doorways = () if plan is None else plan.doorways
    plain_walls = () if plan is None else plan.plain_walls
    lights: list[Light] = []
    paint = WALL_PAINT[rng.integers(len(WALL_PAINT))]
    wall = _plain(rng, b, paint, rng.uniform(0.02, 0.06))
    accent_kind = rng.choice(["plain", "stripes", "bricks", "stone", "tiles"], p=[0.35, 0.2, 0.2, 0.15, 0.1])
    if accent_kind == "plain":
        accent = wall
    else:
        c1 = _jitter(rng, VIVID[rng.integers(len(VIVID))] if accent_kind == "stripes" else (0.6, 0.35, 0.28)
                     if accent_kind == "bricks" else (0.6, 0.58, 0.55))
        accent = b.material(Material(accent_kind, c1, _jitter(rng, (0.8, 0.78, 0.74)),
                                     {"stripes": 0.15, "bricks": 0.25, "stone": 0.3, "tiles": 0.2}[accent_kind],
                                     rng.uniform(0.5, 0.9), int(rng.integers(1 << 30))))
    floor_kind = rng.choice(["wood", "tiles", "noise", "stone"], p=[0.45, 0.25, 0.2, 0.1])
    if floor_kind == "wood":
        floor_mat = _wood(rng, b, rng.uniform(0.06, 0.12))
    elif floor_kind == "tiles":
        floor_mat = b.material(Material("tiles", _jitter(rng, (0.7, 0.68, 0.62)), _jitter(rng, (0.45, 0.43, 0.4)),
                                        rng.uniform(0.3, 0.6), 0.3, int(rng.integers(1 << 30)), specular=0.3))
    elif floor_kind == "noise":
        c = _jitter(rng, FABRIC[rng.integers(len(FABRIC))])
        floor_mat = b.material(Material("noise", c, c * 0.7, 0.02, 0.8, int(rng.integers(1 << 30))))
    else:
        floor_mat = b.material(Material("stone", _jitter(rng, (0.55, 0.53, 0.5)), _jitter(rng, (0.35, 0.34, 0.33)),
                                        0.25, 0.8, int(rng.integers(1 << 30))))
    ceiling = _plain(rng, b, (0.9, 0.9, 0.88), 0.02)

    b.add_quad([0, 0, 0], [W, 0, 0], [0, D, 0], floor_mat)
    b.add_quad([0, 0, H], [0, D, 0], [W, 0, 0], ceiling)
    accent_wall = rng.integers(4)
    frames = [([0, 0, 0], [1, 0, 0], [0, 1, 0], W), ([W, D, 0], [-1, 0, 0], [0, -1, 0], W),
              ([0, D, 0], [0, -1, 0], [1, 0, 0], D), ([W, 0, 0], [0, 1, 0], [-1, 0, 0], D)]
    for k, (o, a, nrm, length) in enumerate(frames):
        o, a, nrm = (np.asarray(x, np.float64) for x in (o, a, nrm))
        passages = [(d.s0, d.s1, 0.0, d.height, d.depth, None) for d in doorways if d.wall == k]
        openings = passages or ([] if k in plain_walls else _plan_openings(rng, length, H, b, lights, (o, a, nrm)))
        _wall(b, o, a, nrm, length, H, accent if k == accent_wall else wall, openings)
        skirting = _plain(rng, b, (0.9, 0.9, 0.9) if rng.random() < 0.5 else (0.3, 0.25, 0.2), 0.03)
        prev = 0.0
        for s0, s1, h0, *_ in sorted(openings) + [(length, length, 1.0)]:
            if h0 > 0.1 and s1 > prev:
                seg = s0 - prev if s0 < length else length - prev
                if seg > 0.05:
                    c = o + (prev + seg / 2) * a + nrm * 0.008 + [0, 0, 0.05]
                    b.add_box(c, np.abs(a * seg + nrm * 0.016) + [0, 0, 0.1], skirting, obstacle=False)
            prev = s1 if h0 <= 0.1 else prev
        for _ in range(int(rng.integers(0, 3))):  # pictures and posters
            w, h = rng.uniform(0.3, 1.2), rng.uniform(0.3, 0.9)
            s = rng.uniform(w / 2 + 0.1, max(w / 2 + 0.11, length - w / 2 - 0.1))
            z = rng.uniform(1.2, min(H - 0.2 - h / 2, 1.9))
            c = o + s * a + nrm * 0.02 + [0, 0, z]
            mat = _textured(rng, b)
            if not any(s - w / 2 < e1 + 0.1 and s + w / 2 > e0 - 0.1 for e0, e1, *_ in passages):
                b.add_box(c, np.abs(a * w + nrm * 0.03) + [0, 0, h], mat, obstacle=False)

    floor = _Floor(W, D)
    reserved = [] if plan is None else [np.asarray(q, np.float64) for q in plan.keep_free]
    for q in reserved:
        floor.take(q)
    furniture = [(_shelf, (0.3, 0.45), (0.6, 1.6)), (_cabinet, (0.4, 0.6), (0.6, 1.8)),
                 (_sofa, (0.8, 1.0), (1.4, 2.4)), (_bed, (1.9, 2.1), (1.0, 1.8)),
                 (_desk_with_monitor, (0.6, 0.8), (1.0, 1.6))]
    n_wall = int(rng.integers(2, 4 + int(W * D / 12)))
    for _ in range(n_wall * 3):
        fn, dr, wr = furniture[rng.integers(len(furniture))]
        _against_wall(rng, b, floor, W, D, rng.uniform(*dr), rng.uniform(*wr), fn)
        if len(floor.boxes) - len(reserved) >= n_wall:
            break
    for _ in range(int(rng.integers(1, 2 + int(W * D / 25)))):
        _table(rng, b, floor, [rng.uniform(1, W - 1), rng.uniform(1, D - 1), 0], rng.uniform(0, np.pi))
    if rng.random() < 0.6:  # rug
        rw, rd = rng.uniform(1.2, min(3, W - 0.5)), rng.uniform(1, min(2.5, D - 0.5))
        rc = [rng.uniform(rw / 2 + 0.2, W - rw / 2 - 0.2), rng.uniform(rd / 2 + 0.2, D - rd / 2 - 0.2), 0.004]
        b.add_box(rc, [rw, rd, 0.008], _textured(rng, b), obstacle=False)
    for _ in range(int(rng.integers(2, 6 + int(W * D / 10)))):
        _floor_item(rng, b, floor, W, D)
    if rng.random() < 0.3:  # a column
        c = [rng.uniform(1, W - 1), rng.uniform(1, D - 1), 0]
        fp = _footprint(c, [0.5, 0.5], 0)
        if floor.free(fp):
            floor.take(fp)
            b.add_box(np.add(c, [0, 0, H / 2]), [0.4, 0.4, H], wall)

    n_lamps = min(3, int(rng.integers(1, 2 + int(W * D / 20))))
    lamp_mat = b.material(Material("emissive", np.array([1.0, 0.97, 0.9], np.float32), scale=1.0, contrast=0.0,
                                   emission=6.0))
    warm = rng.uniform(0, 1)
    for k in range(n_lamps):
        p = np.array([rng.uniform(0.2, 0.8) * W, rng.uniform(0.2, 0.8) * D, H])
        b.add_box(p - [0, 0, 0.03], [0.5, 0.5, 0.06] if rng.random() < 0.5 else [1.2, 0.2, 0.06], lamp_mat,
                  obstacle=False)
        color = np.array([1.0, 0.9 + 0.1 * (1 - warm), 0.75 + 0.25 * (1 - warm)]) * rng.uniform(1.2, 2.0)
        lights.append(Light(color=color, position=p - [0, 0, 0.25], falloff=rng.uniform(2.0, 3.5), shadows=k < 2))
    ambient = np.array([0.18, 0.18, 0.19]) * rng.uniform(0.6, 1.3)
    anchors = np.array([(q[0] + q[1]) / 2 for q in floor.boxes[len(reserved):]] or [[W / 2, D / 2]])
    anchors = np.concatenate([anchors, rng.uniform(0.4, 1.0, (len(anchors), 1))], 1)
    return Room(b, (W, D, H), lights, ambient, anchors)


# ----------------------------------------------------------------------------------------------- outdoor

def _building(rng, b: Builder, x0, x1, y_front, depth, facing, height) -> None:
    """A block from x0 to x1 whose facade at y = y_front faces +y (facing = 1) or -y (-1)."""
    kind = rng.choice(["bricks", "plain", "stone", "noise", "tiles"], p=[0.3, 0.3, 0.2, 0.1, 0.1])
    base_c = {"bricks": (0.55, 0.3, 0.22), "plain": WALL_PAINT[rng.integers(len(WALL_PAINT))],
              "stone": (0.62, 0.58, 0.5), "noise": (0.7, 0.65, 0.55), "tiles": (0.5, 0.5, 0.52)}[kind]
    scale = {"bricks": 0.3, "plain": 1.0, "stone": 0.5, "noise": 0.3, "tiles": 0.8}[kind]
    facade = b.material(Material(kind, _jitter(rng, base_c), _jitter(rng, (0.75, 0.73, 0.7)), scale,
                                 rng.uniform(0.4, 0.9) if kind != "plain" else 0.06, int(rng.integers(1 << 30))))
    w = x1 - x0
    cy = y_front - facing * depth / 2
    b.add_box([(x0 + x1) / 2, cy, height / 2], [w, depth, height], facade)
    glass = b.material(Material("glass", _jitter(rng, (0.25, 0.3, 0.35)), scale=0.8, contrast=0.3,
                                seed=int(rng.integers(1 << 30)), specular=0.8))
    frame = _plain(rng, b, (0.9, 0.9, 0.88) if rng.random() < 0.5 else (0.2, 0.2, 0.22), 0.03)
    floor_h = rng.uniform(2.8, 3.5)
    n_floors = int(height // floor_h)
    win_w = rng.uniform(0.9, 1.6)
    spacing = win_w + rng.uniform(0.8, 2.0)
    n_cols = max(1, int((w - 1.0) // spacing))
    start = x0 + (w - n_cols * spacing) / 2 + spacing / 2
    for f in range(n_floors):
        z0 = f * floor_h
        for c in range(n_cols):
            x = start + c * spacing
            if f == 0:
                if rng.random() < 0.35:  # door
                    b.add_box([x, y_front + facing * 0.04, 1.1], [1.2, 0.08, 2.2], _wood(rng, b, 0.1), obstacle=False)
                elif rng.random() < 0.6:  # shop window
                    b.add_box([x, y_front + facing * 0.03, 1.5], [spacing * 0.85, 0.06, 2.0], glass, obstacle=False)
                continue
            wh = floor_h * rng.uniform(0.45, 0.55)
            zc = z0 + floor_h * 0.5
            b.add_box([x, y_front + facing * 0.06, zc], [win_w + 0.16, 0.06, wh + 0.16], frame, obstacle=False)
            b.add_box([x, y_front + facing * 0.1, zc], [win_w, 0.04, wh], glass, obstacle=False)
            b.add_box([x, y_front + facing * 0.15, zc - wh / 2 - 0.1], [win_w + 0.3, 0.3, 0.08], frame, obstacle=False)
        if f > 0 and rng.random() < 0.25:  # balcony
            bx = start + rng.integers(n_cols) * spacing
            slab = _plain(rng, b, (0.7, 0.7, 0.7), 0.05)
            b.add_box([bx, y_front + facing * 0.6, z0 + 0.1], [win_w + 1.2, 1.2, 0.15], slab, obstacle=False)
            b.add_box([bx, y_front + facing * 1.17, z0 + 0.65], [win_w + 1.2, 0.05, 0.9], frame, obstacle=False)
    b.add_box([(x0 + x1) / 2, y_front + facing * 0.1, height + 0.1], [w + 0.2, 0.4, 0.25], frame, obstacle=False)


def _tree(rng, b: Builder, base) -> None:
    bark = b.material(Material("noise", _jitter(rng, (0.35, 0.27, 0.2)), _jitter(rng, (0.2, 0.15, 0.1)), 0.05, 1.0,
                               int(rng.integers(1 << 30))))
    leaves = b.material(Material("noise", _jitter(rng, (0.18, 0.35, 0.12)), _jitter(rng, (0.35, 0.5, 0.18)), 0.1, 1.0,
                                 int(rng.integers(1 << 30))))
    h = rng.uniform(2.5, 4.5)
    b.add_cylinder(base, rng.uniform(0.12, 0.22), h, bark, sections=12)
    for _ in range(int(rng.integers(2, 4))):
        r = rng.uniform(1.0, 2.0)
        b.add_ellipsoid(np.asarray(base) + [rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), h + r * 0.6],
                        [r, r, r * 0.9], leaves, subdivisions=3, bumps=0.3, seed=int(rng.integers(1000)))


def _car(rng, b: Builder, c, yaw) -> None:
    paint = _plain(rng, b, specular=0.7, contrast=0.03)
    dark = _plain(rng, b, (0.05, 0.05, 0.06), 0.02, 0.2)
    L, Wd = rng.uniform(3.8, 4.6), rng.uniform(1.7, 1.9)
    b.add_box(_local(c, yaw, [0, 0, 0.65]), [L, Wd, 0.7], paint, yaw)
    b.add_box(_local(c, yaw, [-0.2, 0, 1.25]), [L * 0.55, Wd * 0.9, 0.5], dark, yaw)
    for sx in (-1, 1):
        for sy in (-1, 1):
            b.add_box(_local(c, yaw, [sx * L * 0.32, sy * Wd * 0.45, 0.32]), [0.64, 0.22, 0.64], dark, yaw)


def outdoor_world(rng: np.random.Generator) -> World:
    """A street, a courtyard or a single facade, 5 to 40 m deep, under sun and sky."""
    b = Builder()
    layout = rng.choice(["street", "courtyard", "facade"])
    asphalt = b.material(Material("noise", _jitter(rng, (0.25, 0.25, 0.26)), _jitter(rng, (0.38, 0.37, 0.36)), 0.02,
                                  0.9, int(rng.integers(1 << 30))))
    paving = b.material(Material(rng.choice(["tiles", "bricks", "stone"]), _jitter(rng, (0.6, 0.57, 0.52)),
                                 _jitter(rng, (0.4, 0.38, 0.35)), rng.uniform(0.3, 0.6), 0.5, int(rng.integers(1 << 30))))
    half = rng.uniform(5.0, 9.0) if layout != "courtyard" else rng.uniform(8.0, 15.0)
    length = 36.0
    b.add_quad([-length - 10, -half - 20, 0], [2 * length + 20, 0, 0], [0, 2 * half + 40, 0], paving)
    if layout == "street":
        road = half - rng.uniform(2.0, 3.5)
        b.add_quad([-length - 10, -road, 0.005], [2 * length + 20, 0, 0], [0, 2 * road, 0], asphalt)

    def row(y_front, facing, x_from, x_to):
        x = x_from
        while x < x_to - 3:
            w = min(rng.uniform(6, 15), x_to - x)
            _building(rng, b, x, x + w, y_front, rng.uniform(8, 12), facing, rng.uniform(6, 22))
            x += w + (rng.uniform(0, 3) if rng.random() < 0.2 else 0)

    if layout == "courtyard":
        length = half + rng.uniform(0, 6)
    row(half, -1, -length, length)
    if layout != "facade":
        row(-half, 1, -length, length)
    else:
        wall = b.material(Material("stone", _jitter(rng, (0.5, 0.5, 0.48)), _jitter(rng, (0.3, 0.3, 0.3)), 0.4, 0.7,
                                   int(rng.integers(1 << 30))))
        b.add_box([0, -half - 0.2, 0.5], [2 * length, 0.4, 1.0], wall)
        for _ in range(int(rng.integers(3, 7))):
            _tree(rng, b, [rng.uniform(-length, length), -half - rng.uniform(3, 12), 0])
    for side in (-1, 1):  # close the ends so nothing is farther than about 40 m
        end_depth = 10.0
        x_front = side * (length + 0.5)
        cx = x_front + side * end_depth / 2
        facade = b.material(Material("bricks", _jitter(rng, (0.5, 0.32, 0.25)), _jitter(rng, (0.7, 0.7, 0.68)), 0.3,
                                     0.7, int(rng.integers(1 << 30))))
        b.add_box([cx, 0, 8], [end_depth, 2 * half + 30, 16], facade)
    for _ in range(int(rng.integers(2, 6))):
        x = rng.uniform(-length + 4, length - 4)
        y = rng.choice([-1, 1]) * (half - rng.uniform(1.0, 2.0))
        _tree(rng, b, [x, y, 0]) if rng.random() < 0.5 else b.add_cylinder(
            [x, y, 0], 0.08, rng.uniform(3.5, 5), _plain(rng, b, (0.2, 0.22, 0.2), 0.02, 0.3), sections=10)
    if layout == "street":
        for _ in range(int(rng.integers(1, 5))):
            side = rng.choice([-1, 1])
            _car(rng, b, [rng.uniform(-length + 6, length - 6), side * (road - 1.3), 0], rng.uniform(-0.05, 0.05))
    sun_dir = np.array([np.cos(a := rng.uniform(0, 2 * np.pi)), np.sin(a), rng.uniform(0.5, 1.5)])
    sun = Light(color=np.array([1.0, 0.95, 0.85]) * rng.uniform(2.0, 3.0), direction=sun_dir, shadows=True)
    ambient = np.array([0.42, 0.47, 0.55]) * rng.uniform(0.6, 1.1)
    anchors = np.array([[rng.uniform(-length + 5, length - 5), s * half, rng.uniform(2, 8)]
                        for s in (-1, 1) for _ in range(6)])
    return b.build(lights=[sun], ambient=ambient, background=np.ones(3, np.float32) * rng.uniform(0.9, 1.4), sky=True,
                   free_box=np.array([[-length + 2, -half + 1.0, 1.3], [length - 2, half - 1.0, 2.2]], np.float32),
                   family="outdoor", anchors=anchors.astype(np.float32),
                   meta={"size": (2 * length, 2 * half, 20), "height": (1.4, 2.0), "step": rng.uniform(1.0, 4.0),
                         "min_depth": 4.0, "min_valid": 0.35, "max_median_depth": 40.0, "max_overlap": 0.95})


# ----------------------------------------------------------------------------------------------- object

def _blobs(rng, b: Builder, mats: list[int], size: float, tall: tuple[float, float] = (0.8, 1.4)) -> None:
    """Bumpy ellipsoids of about ``size`` stacked upwards from z = 0, one per material; ``tall``: z/x aspect range."""
    for k, mat in enumerate(mats):
        r = size / 2 * rng.uniform(0.6, 1.0) * np.array([1, rng.uniform(0.7, 1.1), rng.uniform(*tall)])
        c = np.array([rng.uniform(-0.2, 0.2) * size, rng.uniform(-0.2, 0.2) * size, size / 2 + k * size * 0.35])
        b.add_ellipsoid(c, r, mat, 5, bumps=rng.uniform(0.15, 0.35), seed=int(rng.integers(1000)),
                        R=rot_z(rng.uniform(0, np.pi)))


def _bounds(b: Builder) -> tuple[np.ndarray, float]:
    """Centre (3,) of the bounding box of everything built so far, and its largest side."""
    v = np.concatenate(b._v)
    return (v.min(0) + v.max(0)) / 2, float((v.max(0) - v.min(0)).max())


def object_world(rng: np.random.Generator) -> World:
    """One smooth, weakly textured body-like or organic object of 0.5 to 2 m, on a studio backdrop."""
    b = Builder()
    shape = rng.choice(["body", "organic"], p=[0.6, 0.4])
    low = lambda c: b.material(Material(rng.choice(["plain", "fabric", "noise"], p=[0.5, 0.3, 0.2]), _jitter(rng, c),
                                        _jitter(rng, np.asarray(c) * 0.85), rng.uniform(0.2, 0.6),
                                        rng.uniform(0.03, 0.2), int(rng.integers(1 << 30)),
                                        specular=rng.uniform(0, 0.2)))
    if shape == "body":
        h = rng.uniform(1.5, 1.9)
        skin = low(((0.85, 0.65, 0.52), (0.6, 0.42, 0.3), (0.4, 0.28, 0.2))[rng.integers(3)])
        shirt = low(FABRIC[rng.integers(len(FABRIC))])
        pants = low(FABRIC[rng.integers(len(FABRIC))])
        hip, chest, head = 0.5 * h, 0.72 * h, 0.93 * h
        sw = 0.13 * h
        b.add_ellipsoid([0, 0, chest - 0.03 * h], [0.11 * h, 0.075 * h, 0.16 * h], shirt, 4)
        b.add_ellipsoid([0, 0, hip + 0.02 * h], [0.1 * h, 0.07 * h, 0.07 * h], pants, 4)
        b.add_capsule([0, 0, chest + 0.1 * h], [0, 0, head - 0.05 * h], 0.03 * h, skin)
        b.add_ellipsoid([0, 0.005 * h, head], [0.055 * h, 0.065 * h, 0.075 * h], skin, 4)
        for s in (-1, 1):
            sh = np.array([s * sw, 0, chest + 0.1 * h])
            a1, a2 = rng.uniform(0.1, 0.9), rng.uniform(-0.6, 0.6)
            elbow = sh + 0.17 * h * np.array([s * np.sin(a1), np.sin(a2) * 0.5, -np.cos(a1)])
            hand = elbow + 0.16 * h * np.array([s * np.sin(a1 * 0.5), np.sin(a2), -np.cos(a1 * 0.5)])
            b.add_capsule(sh, elbow, 0.038 * h, shirt)
            b.add_capsule(elbow, hand, 0.03 * h, skin)
            b.add_ellipsoid(hand, [0.03 * h] * 3, skin, 2)
            hp = np.array([s * 0.055 * h, 0, hip])
            knee = hp + np.array([s * rng.uniform(0, 0.04), rng.uniform(-0.05, 0.05), -0.24 * h])
            foot = np.array([knee[0], knee[1] + rng.uniform(-0.03, 0.03), 0.04 * h])
            b.add_capsule(hp, knee, 0.055 * h, pants)
            b.add_capsule(knee, foot, 0.045 * h, pants)
            b.add_ellipsoid(foot + [0, 0.03 * h, -0.02 * h], [0.04 * h, 0.08 * h, 0.025 * h], low((0.15, 0.12, 0.1)), 3)
        center, extent = np.array([0, 0, h / 2]), h
    else:
        size = rng.uniform(0.5, 1.3)
        mat = low(((0.7, 0.68, 0.62), (0.55, 0.5, 0.45), (0.8, 0.75, 0.7), (0.45, 0.5, 0.42))[rng.integers(4)])
        _blobs(rng, b, [mat] * int(rng.integers(1, 4)), size)
        center, extent = _bounds(b)
    lights = [Light(color=np.array([1.0, 0.97, 0.92]) * rng.uniform(1.6, 2.4),
                    position=center + extent * np.array([2 * np.cos(a := rng.uniform(0, 6.3)), 2 * np.sin(a), 1.5]),
                    falloff=4 * extent, shadows=True),
              Light(color=np.array([0.8, 0.85, 1.0]) * rng.uniform(0.4, 0.8),
                    position=center + extent * np.array([2 * np.cos(a + 2.5), 2 * np.sin(a + 2.5), 0.3]),
                    falloff=4 * extent)]
    return b.build(lights=lights, ambient=np.array([0.2, 0.2, 0.21]) * rng.uniform(0.7, 1.2),
                   background=_jitter(rng, (0.3, 0.3, 0.32), 0.2), sky=False,
                   free_box=np.array([center - 3 * extent, center + 3 * extent], np.float32).clip(-100, 100),
                   family="object", anchors=center[None].astype(np.float32),
                   meta={"center": center, "extent": extent, "radius": (extent * 0.75, extent * 1.3),
                         "arc": rng.uniform(np.pi / 2, 1.3 * np.pi), "min_depth": 0.2, "min_valid": 0.08, "max_overlap": 0.98,
                         "max_median_depth": 10 * extent})


# ----------------------------------------------------------------------------------------------- ring

def _all_round(rng, b: Builder) -> int:
    """A strongly textured solid material (the same pattern seen from every side)."""
    kind = ["noise", "marble", "stone", "fabric", "tiles", "stripes"][rng.integers(6)]
    c1 = _jitter(rng, VIVID[rng.integers(len(VIVID))])
    c2 = _jitter(rng, VIVID[rng.integers(len(VIVID))])
    return b.material(Material(kind, c1, c2, rng.uniform(0.02, 0.08), rng.uniform(0.6, 1.0), int(rng.integers(1 << 30)),
                               specular=rng.uniform(0, 0.15)))


def _still_life(rng, b: Builder, size: float) -> None:
    """A low textured slab of about ``size`` with 2 to 5 textured boxes, cylinders and balls on it."""
    slab = np.array([size, size * rng.uniform(0.6, 1.0), size * rng.uniform(0.06, 0.15)])
    b.add_box([0, 0, slab[2] / 2], slab, _all_round(rng, b), rng.uniform(0, np.pi))
    for _ in range(int(rng.integers(2, 6))):
        base = np.array([rng.uniform(-0.3, 0.3) * slab[0], rng.uniform(-0.3, 0.3) * slab[1], slab[2]])
        s = size * rng.uniform(0.12, 0.35)
        kind = rng.integers(3)
        if kind == 0:
            dims = s * rng.uniform(0.6, 1.4, 3)
            b.add_box(base + [0, 0, dims[2] / 2], dims, _all_round(rng, b), rng.uniform(0, np.pi))
        elif kind == 1:
            b.add_cylinder(base, s / 2, s * rng.uniform(0.8, 2.0), _all_round(rng, b), sections=32)
        else:
            b.add_ellipsoid(base + [0, 0, s / 2], [s / 2] * 3, _all_round(rng, b), subdivisions=3)


def ring_world(rng: np.random.Generator) -> World:
    """One compact object of 0.3 to 1 m, strongly textured all around, alone in front of a dark backdrop.

    Depth is valid on the object only. Lights stand all around it (a key light with shadows and two
    fills), so no side is black.
    """
    b = Builder()
    size = rng.uniform(0.3, 1.0)
    if rng.random() < 0.5:
        _blobs(rng, b, [_all_round(rng, b) for _ in range(int(rng.integers(1, 3)))], size, tall=(0.55, 0.9))
    else:
        _still_life(rng, b, size)
    center, extent = _bounds(b)
    a = rng.uniform(0, 2 * np.pi)
    lights = [Light(color=np.array([1.0, 0.97, 0.92]) * rng.uniform(1.6, 2.2) * (0.45 if k else 1.0),
                    position=center + extent * np.array([3 * np.cos(a + k * 2.1), 3 * np.sin(a + k * 2.1),
                                                         rng.uniform(0.5, 2.0)]),
                    falloff=5 * extent, shadows=k == 0) for k in range(3)]
    return b.build(lights=lights, ambient=np.array([0.25, 0.25, 0.26]) * rng.uniform(0.8, 1.2),
                   background=np.full(3, rng.uniform(0.01, 0.06), np.float32), sky=False,
                   free_box=np.array([center - 100 * extent, center + 100 * extent], np.float32),
                   family="ring", anchors=center[None].astype(np.float32),
                   meta={"center": center, "extent": extent, "min_depth": 0.2 * extent, "min_valid": 0.05,
                         "max_median_depth": 100 * extent})
