"""A synthetic world: one textured triangle mesh with lights, built from small primitives.

World axes are z-up (gravity along -z), metres. Every face carries a material index and three corner
normals (flat for boxes, interpolated for curved parts), so the renderer shades curved surfaces
smoothly while the geometry stays exact.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh

from ggpt.synth.texture import Material


@dataclass
class Light:
    """A point light (``position``) or a distant sun (``direction`` towards the light).

    ``falloff`` is the distance at which a point light's intensity has halved (inverse-square beyond).
    Only lights with ``shadows`` cast shadow rays (one extra ray per pixel each). ``region`` (2, 3), an
    axis-aligned box (min, max), limits a light to the surfaces inside it (a lamp lights its own room of
    a suite, not the next one through the wall); None lights everything.
    """

    color: np.ndarray
    position: np.ndarray | None = None
    direction: np.ndarray | None = None
    falloff: float = 3.0
    shadows: bool = False
    region: np.ndarray | None = None


@dataclass
class World:
    """The mesh, its materials and lights, and where cameras may stand.

    Attributes:
        vertices: (V, 3) float32.
        faces: (F, 3) int32.
        corner_normals: (F, 3, 3) float32 unit normals at each face corner.
        face_material: (F,) int32 index into ``materials``.
        materials: the materials.
        lights: the lights.
        ambient: (3,) ambient radiance.
        background: (3,) colour where a ray hits nothing (depth invalid there).
        sky: whether the background is a sky (outdoor) rather than a flat backdrop.
        obstacles: (B, 2, 3) axis-aligned boxes (min, max) that no camera may enter.
        free_box: (2, 3) the box cameras must stay inside.
        family: "indoor", "outdoor" or "object".
        anchors: (A, 3) interesting points to look at (furniture, facades, the object).
        meta: family-specific parameters for view sampling.
    """

    vertices: np.ndarray
    faces: np.ndarray
    corner_normals: np.ndarray
    face_material: np.ndarray
    materials: list[Material]
    lights: list[Light]
    ambient: np.ndarray
    background: np.ndarray
    sky: bool
    obstacles: np.ndarray
    free_box: np.ndarray
    family: str
    anchors: np.ndarray
    meta: dict = field(default_factory=dict)

    def trimesh(self) -> trimesh.Trimesh:
        """The geometry as a trimesh (no processing, so face indices match)."""
        return trimesh.Trimesh(self.vertices.astype(np.float64), self.faces, process=False)

    def camera_ok(self, center: np.ndarray, margin: float = 0.15) -> bool:
        """Whether a camera centre is inside the free box and outside every obstacle (with a margin)."""
        lo, hi = self.free_box
        if (center < lo).any() or (center > hi).any():
            return False
        if len(self.obstacles):
            inside = ((center > self.obstacles[:, 0] - margin) & (center < self.obstacles[:, 1] + margin)).all(1)
            if inside.any():
                return False
        return True


def rot_z(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], np.float64)


class Builder:
    """Accumulates primitives into one mesh; each ``add_*`` takes a material index."""

    def __init__(self) -> None:
        self._v: list[np.ndarray] = []
        self._f: list[np.ndarray] = []
        self._n: list[np.ndarray] = []
        self._m: list[np.ndarray] = []
        self._count = 0
        self.materials: list[Material] = []
        self.obstacles: list[np.ndarray] = []

    def material(self, m: Material) -> int:
        self.materials.append(m)
        return len(self.materials) - 1

    def add_triangles(self, v: np.ndarray, f: np.ndarray, mat: int, vertex_normals: np.ndarray | None = None) -> None:
        """Raw triangles; flat normals unless ``vertex_normals`` (V, 3) is given."""
        v = np.asarray(v, np.float64)
        f = np.asarray(f, np.int64)
        if vertex_normals is None:
            fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
            fn /= np.linalg.norm(fn, axis=1, keepdims=True).clip(1e-12)
            cn = np.repeat(fn[:, None], 3, axis=1)
        else:
            vn = vertex_normals / np.linalg.norm(vertex_normals, axis=1, keepdims=True).clip(1e-12)
            cn = vn[f]
        self._v.append(v)
        self._f.append(f + self._count)
        self._n.append(cn)
        self._m.append(np.full(len(f), mat, np.int32))
        self._count += len(v)

    def add_quad(self, origin, u, v, mat: int) -> None:
        """Parallelogram origin + a u + b v, a, b in [0, 1]; normal u x v."""
        o, u, v = (np.asarray(x, np.float64) for x in (origin, u, v))
        self.add_triangles(np.stack([o, o + u, o + u + v, o + v]), np.array([[0, 1, 2], [0, 2, 3]]), mat)

    def add_box(self, center, size, mat: int, yaw: float = 0.0, obstacle: bool = True) -> None:
        """Axis-aligned (then rotated by ``yaw`` about z) box with outward normals."""
        box = trimesh.creation.box(extents=size)
        R = rot_z(yaw)
        v = box.vertices @ R.T + np.asarray(center, np.float64)
        self.add_triangles(v, box.faces, mat)
        if obstacle:
            self.obstacles.append(np.stack([v.min(0), v.max(0)]))

    def add_mesh(self, mesh: trimesh.Trimesh, mat: int, smooth: bool = True, obstacle: bool = True) -> None:
        self.add_triangles(mesh.vertices, mesh.faces, mat, mesh.vertex_normals if smooth else None)
        if obstacle:
            self.obstacles.append(np.stack([mesh.vertices.min(0), mesh.vertices.max(0)]))

    def add_cylinder(self, base, radius: float, height: float, mat: int, sections: int = 24,
                     obstacle: bool = True) -> None:
        """Upright cylinder with smooth sides and flat caps, standing on ``base``."""
        base = np.asarray(base, np.float64)
        a = np.linspace(0, 2 * np.pi, sections, endpoint=False)
        ring = np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], 1)
        v = np.concatenate([base + radius * ring, base + radius * ring + [0, 0, height]])
        i = np.arange(sections)
        j = (i + 1) % sections
        side = np.concatenate([np.stack([i, j, j + sections], 1), np.stack([i, j + sections, i + sections], 1)])
        self.add_triangles(v, side, mat, vertex_normals=np.concatenate([ring, ring]))
        for z, flip in ((0.0, True), (height, False)):
            c = base + [0, 0, z]
            pts = np.concatenate([c[None], c + radius * ring])
            tri = np.stack([np.zeros(sections, int), 1 + i, 1 + j], 1)
            self.add_triangles(pts, tri[:, ::-1] if flip else tri, mat)
        if obstacle:
            self.obstacles.append(np.stack([base - [radius, radius, 0], base + [radius, radius, height]]))

    def add_ellipsoid(self, center, radii, mat: int, subdivisions: int = 3, bumps: float = 0.0, seed: int = 0,
                      R: np.ndarray | None = None, obstacle: bool = True) -> None:
        """Smooth ellipsoid, optionally with low-frequency radial bumps (organic shapes)."""
        from ggpt.synth.texture import fbm

        s = trimesh.creation.icosphere(subdivisions=subdivisions)
        v = s.vertices.copy()
        if bumps:
            v *= (1 + bumps * (fbm(v.astype(np.float32) * 1.3 + seed, 3, seed) - 0.5) * 2)[:, None]
        v = v * np.asarray(radii, np.float64)
        if R is not None:
            v = v @ R.T
        v = v + np.asarray(center, np.float64)
        mesh = trimesh.Trimesh(v, s.faces, process=False)
        self.add_mesh(mesh, mat, smooth=True, obstacle=obstacle)

    def add_capsule(self, p0, p1, radius: float, mat: int, obstacle: bool = True) -> None:
        """Smooth capsule between two points (limbs)."""
        p0, p1 = np.asarray(p0, np.float64), np.asarray(p1, np.float64)
        axis = p1 - p0
        length = float(np.linalg.norm(axis))
        cap = trimesh.creation.capsule(height=length, radius=radius, count=[16, 16])
        z = axis / max(length, 1e-9)
        T = trimesh.geometry.align_vectors([0, 0, 1], z)
        v = cap.vertices @ T[:3, :3].T + (p0 + p1) / 2
        self.add_mesh(trimesh.Trimesh(v, cap.faces, process=False), mat, smooth=True, obstacle=obstacle)

    def merge(self, other: "Builder", rotation: np.ndarray | None = None, offset=(0.0, 0.0, 0.0)) -> None:
        """Add everything ``other`` built, moved by ``x -> rotation @ x + offset``, with its materials.

        ``rotation`` (3, 3) must be a rotation by a multiple of 90 degrees about z (None: identity), so that
        the obstacle boxes stay axis-aligned and exact.
        """
        R = np.eye(3) if rotation is None else np.asarray(rotation, np.float64)
        if not (np.allclose(R @ R.T, np.eye(3)) and np.allclose(np.abs(R).sum(0), 1) and R[2, 2] == 1):
            raise ValueError(f"Builder.merge: rotation must be a multiple of 90 degrees about z, got {R.tolist()}")
        t = np.asarray(offset, np.float64)
        first = len(self.materials)
        self.materials.extend(other.materials)
        start = 0  # where each of other's vertex blocks begins in its own numbering
        for v, f, n, m in zip(other._v, other._f, other._n, other._m):
            self._v.append(v @ R.T + t)
            self._f.append(f - start + self._count)
            self._n.append(n @ R.T)
            self._m.append(m + first)
            self._count += len(v)
            start += len(v)
        for box in other.obstacles:
            corners = box @ R.T + t
            self.obstacles.append(np.stack([corners.min(0), corners.max(0)]))

    def build(self, **kwargs) -> World:
        v = np.concatenate(self._v).astype(np.float32)
        f = np.concatenate(self._f).astype(np.int32)
        n = np.concatenate(self._n).astype(np.float32)
        m = np.concatenate(self._m)
        obstacles = np.stack(self.obstacles).astype(np.float32) if self.obstacles else np.zeros((0, 2, 3), np.float32)
        return World(v, f, n, m, self.materials, obstacles=obstacles, **kwargs)
