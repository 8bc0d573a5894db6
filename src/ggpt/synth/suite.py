"""Worlds for the long walk-through split: a suite of rooms (indoor) and a winding lane (outdoor).

Both are staircases of axis-aligned cells, each one east or north of the one before, so that cells never
overlap (rooms may meet only through a wall) and a view down one cell sees little of the cells two or
more steps on. Each world carries its walking route and free space for ``ggpt.synth.walk``:

- ``meta["route"]`` (P, 2): corners of a polyline over free floor from the first cell to the last;
  furniture keeps ``ROUTE_CLEARANCE`` (indoor) or more (outdoor) away from it;
- ``meta["cells"]`` (C, 2, 3): boxes (min, max) of the walkable space (rooms, doorways, lane legs); with
  ``World.obstacles`` (furniture, walls, buildings, street furniture) they define where a camera may be.

``suite_world``: rooms of 3.5 to 6 m (the ``indoor_world`` room: furniture, clutter, recesses, lamps)
joined by doorways through 15 cm walls; a lamp lights its own room only (``Light.region``).
``lane_world``: an old-town lane 5 to 7 m wide between rows of ``outdoor`` buildings, turning left and
right every 9 to 15 m, with lamp posts, planters, benches and parked cars, under sun and sky.
"""

from __future__ import annotations

import numpy as np

from ggpt.synth.families import Doorway, RoomPlan, _building, _car, _jitter, _plain, indoor_room
from ggpt.synth.texture import Material
from ggpt.synth.world import Builder, Light, World, rot_z

WALL = 0.15  # thickness of the walls between rooms (m)
ROUTE_CLEARANCE = 0.65  # half-width of the floor band along the route that no furniture takes (m)
EAST, NORTH = 0, 1
_AXIS = np.eye(2)


def _staircase(rng: np.random.Generator, count: int) -> list[int]:
    """Directions (EAST / NORTH) of ``count`` steps: a random first one, then a fair coin, never thrice alike."""
    out: list[int] = []
    for _ in range(count):
        d = int(rng.integers(2))
        if len(out) >= 2 and out[-1] == out[-2]:
            d = 1 - out[-1]
        out.append(d)
    return out


# ----------------------------------------------------------------------------------------------- indoor

DOOR_RUN = 0.7  # the route runs straight this far either side of a doorway (m)


def _room_route(entry: np.ndarray, entry_dir: int, exit_: np.ndarray, exit_dir: int) -> list[np.ndarray]:
    """Corners of a route through a room from ``entry`` to ``exit_`` (doorway centres on its walls).

    ``entry_dir`` / ``exit_dir``: the direction of travel through each doorway (EAST / NORTH). The route
    goes straight through a doorway for ``DOOR_RUN`` and diagonally across the room between.
    """
    inside = entry + DOOR_RUN * _AXIS[entry_dir]
    before = exit_ - DOOR_RUN * _AXIS[exit_dir]
    return [entry, inside, before, exit_]


def _free_bands(route: list[np.ndarray], lo: np.ndarray, hi: np.ndarray, every: float = 0.25
                ) -> tuple[np.ndarray, ...]:
    """(2, 2) room-local floor boxes, half-width ``ROUTE_CLEARANCE``, centred every ``every`` m along a route
    (their union covers the band along it, diagonal legs too)."""
    out = []
    for p, q in zip(route[:-1], route[1:]):
        k = max(1, int(np.ceil(np.linalg.norm(q - p) / every)))
        for c in p + (q - p) * np.linspace(0, 1, k + 1)[:, None]:
            out.append(np.clip(np.stack([c - ROUTE_CLEARANCE, c + ROUTE_CLEARANCE]), lo, hi) - lo)
    return tuple(out)


def suite_world(rng: np.random.Generator, rooms: int) -> World:
    """A suite of ``rooms`` furnished rooms in a staircase, one doorway between consecutive rooms.

    Room k + 1 lies east or north of room k behind a ``WALL`` thick wall; the doorway (1.1 to 1.4 m wide,
    2.05 to 2.2 m high) sits where both rooms overlap along that wall, at least 35 cm from a corner and, if
    the route turns in a room, at least 1.2 m from the wall the route comes from. The route (``_room_route``)
    starts 0.6 m inside the first room (at most 3 m from its doorway) and ends 1 m before the far wall of the last.
    """
    if rooms < 1:
        raise ValueError(f"suite_world: rooms must be >= 1, got {rooms}")
    dirs = _staircase(rng, rooms + 1)  # dirs[k]: how the walk leaves room k (the last one: where it heads)
    size = rng.uniform(3.5, 6.0, (rooms, 2))
    lo = np.zeros((rooms, 2))
    for k in range(1, rooms):
        d, o = dirs[k - 1], 1 - dirs[k - 1]
        lo[k, d] = lo[k - 1, d] + size[k - 1, d] + WALL
        lo[k, o] = rng.uniform(lo[k - 1, o], lo[k - 1, o] + size[k - 1, o] - 2.6)
    hi = lo + size
    half = rng.uniform(0.55, 0.7, max(rooms - 1, 0))
    door_h = rng.uniform(2.05, 2.2, max(rooms - 1, 0))
    centers = []
    for k in range(rooms - 1):  # the doorway from room k to room k + 1, on the coordinate o across the walk
        d, o = dirs[k], 1 - dirs[k]
        a, b = max(lo[k, o], lo[k + 1, o]) + 0.35 + half[k], min(hi[k, o], hi[k + 1, o]) - 0.35 - half[k]
        if k > 0 and dirs[k - 1] != d:  # room k turns: keep off the wall its route came in through
            a = max(a, lo[k, o] + 1.2)
        if dirs[k + 1] != d:  # room k + 1 turns: keep off the wall it leaves through
            b = min(b, hi[k + 1, o] - 1.2)
        if a > b:
            raise RuntimeError(f"suite_world: no room for the doorway between rooms {k} and {k + 1}")
        centers.append(rng.uniform(a, b))
    route: list[np.ndarray] = []
    cells, walls = [], []
    b = Builder()
    lights: list[Light] = []
    ambient, anchors = [], []
    for k in range(rooms):
        if k == 0:
            d = dirs[0]
            entry = np.empty(2)
            entry[d] = max(lo[0, d] + 0.6, hi[0, d] - 3.0) - DOOR_RUN  # the walk starts at most 3 m from the door
            entry[1 - d] = (lo[0, 1 - d] + hi[0, 1 - d]) / 2
        else:
            d = dirs[k - 1]
            entry = np.empty(2)
            entry[d], entry[1 - d] = lo[k, d], centers[k - 1]
        if k < rooms - 1:
            exit_ = np.empty(2)
            exit_[dirs[k]], exit_[1 - dirs[k]] = hi[k, dirs[k]], centers[k]
            exit_dir = dirs[k]
        else:
            exit_dir = d
            exit_ = np.empty(2)
            exit_[d], exit_[1 - d] = hi[k, d] - 1.0 + DOOR_RUN, entry[1 - d]
        r = _room_route(entry, d, exit_, exit_dir)
        if k == 0:
            r = r[1:]
        if k == rooms - 1:
            r = r[:-1]
        route.extend(r)
        doorways = []
        if k > 0:  # entering: wall 2 (x = 0) from the west, wall 0 (y = 0) from the south; no sides
            s = centers[k - 1] - lo[k, 1 - dirs[k - 1]]
            if dirs[k - 1] == EAST:
                doorways.append(Doorway(2, size[k, 1] - s - half[k - 1], size[k, 1] - s + half[k - 1], door_h[k - 1]))
            else:
                doorways.append(Doorway(0, s - half[k - 1], s + half[k - 1], door_h[k - 1]))
        if k < rooms - 1:  # leaving: wall 3 (x = W) east, wall 1 (y = D) north; this room draws the sides
            s = centers[k] - lo[k, 1 - dirs[k]]
            if dirs[k] == EAST:
                doorways.append(Doorway(3, s - half[k], s + half[k], door_h[k], WALL))
            else:
                doorways.append(Doorway(1, size[k, 0] - s - half[k], size[k, 0] - s + half[k], door_h[k], WALL))
        plain = _party_walls(k, lo, hi)
        room = indoor_room(rng, RoomPlan(tuple(size[k]), tuple(doorways), _free_bands(r, lo[k], hi[k]), plain))
        H = room.size[2]
        offset = np.array([lo[k, 0], lo[k, 1], 0.0])
        b.merge(room.builder, offset=offset)
        region = np.array([[lo[k, 0] - WALL, lo[k, 1] - WALL, -0.1], [hi[k, 0] + WALL, hi[k, 1] + WALL, H + 0.1]])
        for light in room.lights:
            light.position = light.position + offset
            light.region = region
            lights.append(light)
        ambient.append(room.ambient)
        anchors.append(room.anchors + offset)
        cells.append([[lo[k, 0], lo[k, 1], 0.0], [hi[k, 0], hi[k, 1], H]])
        walls.extend(_wall_slabs(lo[k], hi[k], H, [(dirs[k - 1], centers[k - 1], half[k - 1])] if k > 0 else [],
                                 [(dirs[k], centers[k], half[k])] if k < rooms - 1 else []))
    for k in range(rooms - 1):  # the doorway passages themselves
        d, o = dirs[k], 1 - dirs[k]
        box = np.zeros((2, 3))
        box[:, d] = hi[k, d], hi[k, d] + WALL
        box[:, o] = centers[k] - half[k], centers[k] + half[k]
        box[1, 2] = door_h[k]
        cells.append(box)
    b.obstacles.extend(walls)
    all_lo, all_hi = lo.min(0), hi.max(0)
    return b.build(lights=lights, ambient=np.mean(ambient, 0), background=np.zeros(3, np.float32), sky=False,
                   free_box=np.array([[all_lo[0], all_lo[1], 0.6], [all_hi[0], all_hi[1], 2.0]], np.float32),
                   family="indoor", anchors=np.concatenate(anchors).astype(np.float32),
                   meta={"size": tuple(all_hi - all_lo) + (3.2,), "height": (1.4, 1.7), "min_depth": 0.35,
                         "min_valid": 0.97, "max_median_depth": 12.0, "route": np.array(route),
                         "cells": np.array(cells, np.float64), "layout": "suite", "rooms": rooms})


def _party_walls(k: int, lo: np.ndarray, hi: np.ndarray, depth: float = 0.6) -> tuple[int, ...]:
    """The walls of room k (numbered as ``Doorway.wall``) with another room less than ``depth`` behind them,
    where a recess would poke through into it."""
    out = []
    for wall, (axis, side) in enumerate([(1, 0), (1, 1), (0, 0), (0, 1)]):
        behind = np.stack([lo[k], hi[k]]).copy()
        behind[:, axis] = (lo[k, axis] - depth, lo[k, axis]) if side == 0 else (hi[k, axis], hi[k, axis] + depth)
        if any(j != k and (np.minimum(behind[1], hi[j]) > np.maximum(behind[0], lo[j])).all() for j in range(len(lo))):
            out.append(wall)
    return tuple(out)


def _wall_slabs(lo: np.ndarray, hi: np.ndarray, height: float, entries: list, exits: list) -> list[np.ndarray]:
    """Obstacle boxes (2, 3) for the four walls of a room (the ``WALL`` thick slab just outside it), with
    gaps at its doorways; ``entries`` / ``exits``: (direction, centre, half-width) of each doorway."""
    out = []
    for axis in (0, 1):  # walls at x = lo / hi (axis 0) and y = lo / hi (axis 1)
        along = 1 - axis
        for side, plane in ((0, lo[axis]), (1, hi[axis])):
            gaps = [(c - h, c + h) for d, c, h in (exits if side else entries) if d == axis]
            edges = [lo[along] - WALL] + [g for gap in sorted(gaps) for g in gap] + [hi[along] + WALL]
            for a, e in zip(edges[::2], edges[1::2]):
                box = np.zeros((2, 3))
                box[:, axis] = (plane - WALL, plane) if side == 0 else (plane, plane + WALL)
                box[:, along] = a, e
                box[1, 2] = height
                out.append(box)
    return out


# ----------------------------------------------------------------------------------------------- outdoor

def _leg_side_extent(start: float, length: float, half: float, turn_in: int, turn_out: int, side: int
                     ) -> tuple[float, float]:
    """Where the facade row on one side of a lane leg starts and ends, along the leg.

    ``turn_in`` / ``turn_out``: +1 left, -1 right, 0 none (the lane's ends, closed by a wall) for the turn
    into and out of the leg; ``side``: +1 left, -1 right. A row on the inside of a turn stops ``half`` short of
    the corner, one on the outside runs ``half`` past it, so the rows of two legs meet at the corners.
    """
    a = start - half if turn_in == 0 or turn_in != side else start + half
    b = start + length + half if turn_out == 0 or turn_out != side else start + length - half
    return a, b


def _row(rng, b: Builder, y_front: float, facing: int, x_from: float, x_to: float) -> None:
    """Buildings 6 to 15 m wide and 6 to 12 m high side by side from x_from to x_to, facades at y_front facing +-y (``outdoor``'s)."""
    x = x_from
    while x < x_to - 0.5:
        w = min(rng.uniform(6, 15), x_to - x)
        _building(rng, b, x, x + w, y_front, rng.uniform(8, 12), facing, rng.uniform(6, 12))
        x += w


def _street_furniture(rng, b: Builder, start: float, length: float, half: float) -> None:
    """Lamp posts, planters, benches and (lanes wider than 6.4 m) a parked car along a leg, within 2.1 m of a
    facade, away from its corners."""
    lo, hi = start + half + 1.0, start + length - half - 1.0
    if hi <= lo:
        return
    for _ in range(int(rng.integers(1, 4))):
        x, side = rng.uniform(lo, hi), rng.choice([-1, 1])
        kind = rng.integers(3)
        if kind == 0:
            b.add_cylinder([x, side * (half - 0.5), 0], 0.08, rng.uniform(3.5, 5),
                           _plain(rng, b, (0.2, 0.22, 0.2), 0.02, 0.3), sections=10)
        elif kind == 1:
            r = rng.uniform(0.3, 0.5)
            c = np.array([x, side * (half - 0.4 - r), 0.0])
            b.add_cylinder(c, r, 0.5, _plain(rng, b, (0.55, 0.5, 0.45), 0.1))
            leaves = b.material(Material("noise", _jitter(rng, (0.18, 0.38, 0.12)), _jitter(rng, (0.32, 0.5, 0.2)),
                                         0.05, 1.0, int(rng.integers(1 << 30))))
            b.add_ellipsoid(c + [0, 0, 0.5 + r * 0.6], [r, r, r * 0.8], leaves, subdivisions=3, bumps=0.3,
                            seed=int(rng.integers(1000)))
        else:
            wood = b.material(Material("wood", _jitter(rng, (0.5, 0.33, 0.18)), _jitter(rng, (0.3, 0.2, 0.1)), 0.06,
                                       0.7, int(rng.integers(1 << 30))))
            b.add_box([x, side * (half - 0.6), 0.22], [1.6, 0.5, 0.44], wood)
    if half > 3.2 and rng.random() < 0.6:
        _car(rng, b, [rng.uniform(lo, hi), rng.choice([-1, 1]) * (half - 1.2), 0], rng.uniform(-0.04, 0.04))


def lane_world(rng: np.random.Generator, legs: int) -> World:
    """A lane of ``legs`` straight legs of 9 to 15 m, alternately east and north (a staircase of turns).

    The lane is 5 to 7 m wide between facades; rows of ``outdoor`` buildings line both sides and meet at
    the corners, walls close both ends. The route runs along the middle, 1.2 m to the side at most in
    reach of nothing (street furniture stands within 2.1 m of the facades).
    """
    if legs < 1:
        raise ValueError(f"lane_world: legs must be >= 1, got {legs}")
    b = Builder()
    half = rng.uniform(2.5, 3.5)
    lengths = rng.uniform(9.0, 15.0, legs)
    first = int(rng.integers(2))
    dirs = [(first + k) % 2 for k in range(legs)]
    points = [np.zeros(2)]
    for d, L in zip(dirs, lengths):
        points.append(points[-1] + L * _AXIS[d])
    points = np.array(points)
    paving = b.material(Material(rng.choice(["tiles", "bricks", "stone"]), _jitter(rng, (0.6, 0.57, 0.52)),
                                 _jitter(rng, (0.4, 0.38, 0.35)), rng.uniform(0.3, 0.6), 0.5, int(rng.integers(1 << 30))))
    lo, hi = points.min(0) - half - 30, points.max(0) + half + 30
    b.add_quad([lo[0], lo[1], 0], [hi[0] - lo[0], 0, 0], [0, hi[1] - lo[1], 0], paving)
    turn = [0] + [1 if dirs[k] == EAST and dirs[k + 1] == NORTH else -1 for k in range(legs - 1)] + [0]
    cells = []
    for k in range(legs):
        d = dirs[k]
        start = points[k, d]
        across = points[k, 1 - d]
        local = Builder()  # the leg along local +x, its middle on local y = 0
        for side in (1, -1):
            a, e = _leg_side_extent(start, lengths[k], half, turn[k], turn[k + 1], side)
            _row(rng, local, side * half, -side, a, e)
        _street_furniture(rng, local, start, lengths[k], half)
        for end, sign in ((0, -1), (legs - 1, 1)):
            if k == end:
                x = start + (lengths[k] if sign > 0 else 0) + sign * (half + 5.0)
                wall = local.material(Material("bricks", _jitter(rng, (0.5, 0.32, 0.25)),
                                               _jitter(rng, (0.7, 0.7, 0.68)), 0.3, 0.7, int(rng.integers(1 << 30))))
                local.add_box([x, 0, 8], [10.0, 2 * half + 2, 16], wall)
        if d == EAST:  # local (x, y) -> world (x, across + y)
            b.merge(local, offset=(0.0, across, 0.0))
        else:  # local (x, y) -> world (across - y, x)
            b.merge(local, rotation=rot_z(np.pi / 2).round(), offset=(across, 0.0, 0.0))
        box = np.zeros((2, 3))
        box[:, d] = start - half, start + lengths[k] + half
        box[:, 1 - d] = across - half, across + half
        box[1, 2] = 3.0
        cells.append(box)
    sun_dir = np.array([np.cos(a := rng.uniform(0, 2 * np.pi)), np.sin(a), rng.uniform(0.8, 1.8)])
    sun = Light(color=np.array([1.0, 0.95, 0.85]) * rng.uniform(2.0, 3.0), direction=sun_dir, shadows=True)
    ambient = np.array([0.42, 0.47, 0.55]) * rng.uniform(0.8, 1.2)
    mid = (points.min(0) + points.max(0)) / 2
    return b.build(lights=[sun], ambient=ambient, background=np.ones(3, np.float32) * rng.uniform(0.9, 1.4), sky=True,
                   free_box=np.array([[lo[0], lo[1], 1.0], [hi[0], hi[1], 2.2]], np.float32), family="outdoor",
                   anchors=np.array([[mid[0], mid[1], 3.0]], np.float32),
                   meta={"size": tuple(points.max(0) - points.min(0) + 2 * half) + (18.0,), "height": (1.5, 1.8),
                         "min_depth": 1.0, "min_valid": 0.35, "max_median_depth": 40.0, "route": points,
                         "cells": np.array(cells), "layout": "lane", "legs": legs, "half_width": half})
