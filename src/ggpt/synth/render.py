"""CPU renderer: Embree ray casting (embreex) with exact z-depth and Lambertian + ambient shading.

One primary ray per pixel centre gives the exact z-depth (rays are built with camera-frame z = 1, so
the ray parameter is the z-depth). Shading: solid procedural textures at the hit points, ambient
light, point lights with inverse-square falloff, shadow rays for lights that ask for them, a little
Blinn-Phong gloss; then a camera model: per-view auto-exposure with jitter, white-balance jitter,
vignetting, tone curve, a slight optical blur and sensor noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ggpt.synth.texture import albedo, fbm
from ggpt.synth.world import World


@dataclass
class CameraModel:
    """Per-view photometric effects (all zero gives the plain shaded image).

    Attributes:
        exposure_jitter: std of the log exposure gain around auto-exposure.
        white_balance_jitter: std of the log per-channel gains.
        noise_std: sensor noise at mid-grey (shot-noise scaling).
        blur_sigma: optical blur in pixels (light anti-aliasing).
        vignetting: brightness loss at the image corner.
        meter_surface: auto-exposure meters on surface pixels only (a small object on a dark backdrop),
            else on the whole image.
    """

    exposure_jitter: float = 0.25
    white_balance_jitter: float = 0.04
    noise_std: float = 0.012
    blur_sigma: float = 0.6
    vignetting: float = 0.25
    meter_surface: bool = False


class Renderer:
    """Renders views of one ``World``; build once per world, render many views."""

    def __init__(self, world: World) -> None:
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh

        self.world = world
        self.offset = world.vertices.astype(np.float64).mean(0)
        self._scene = rtcore_scene.EmbreeScene()
        TriangleMesh(self._scene, (world.vertices - self.offset).astype(np.float32), world.faces.astype(np.int32))

    def rays(self, extrinsics: np.ndarray, intrinsics: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
        """World ray origins (3,) and directions (H*W, 3) through pixel centres, camera-frame z = 1."""
        E = np.asarray(extrinsics, np.float64)
        K = np.asarray(intrinsics, np.float64)
        R, t = E[:3, :3], E[:3, 3]
        ys, xs = np.mgrid[0:height, 0:width].astype(np.float32)
        d_cam = np.stack([xs.ravel(), ys.ravel(), np.ones(xs.size, np.float32)], 1)
        M = (np.linalg.inv(K).T @ R).astype(np.float32)  # rows of d_cam @ M are R^T K^-1 (x, y, 1)
        return -R.T @ t, np.einsum("ij,jk->ik", d_cam, M)

    def cast(self, origins: np.ndarray, dirs: np.ndarray) -> dict:
        """Closest hits of rays (world frame). Returns embree's dict (tfar, primID, u, v, Ng)."""
        o = np.broadcast_to(np.asarray(origins, np.float64) - self.offset, dirs.shape)
        return self._scene.run(np.ascontiguousarray(o, np.float32), np.ascontiguousarray(dirs, np.float32), output=1)

    def occluded(self, origins: np.ndarray, dirs: np.ndarray, dists: np.ndarray) -> np.ndarray:
        """(M,) bool, whether each segment origin + t dir, t in (0, dist), hits geometry."""
        o = np.ascontiguousarray(origins - self.offset, np.float32)
        res = self._scene.run(o, np.ascontiguousarray(dirs, np.float32),
                              dists=np.ascontiguousarray(dists, np.float32), query="OCCLUDED")
        return res == 0

    def depth(self, extrinsics: np.ndarray, intrinsics: np.ndarray, width: int, height: int) -> np.ndarray:
        """(H, W) float32 exact z-depth, 0 where the ray hits nothing."""
        o, d = self.rays(extrinsics, intrinsics, width, height)
        hit = self.cast(o, d)
        t = hit["tfar"].astype(np.float32)
        t[hit["primID"] < 0] = 0
        return t.reshape(height, width)

    def render(self, extrinsics: np.ndarray, intrinsics: np.ndarray, width: int, height: int,
               rng: np.random.Generator | None = None, camera: CameraModel | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Render one view.

        Args:
            extrinsics: (4, 4) world-to-camera.
            intrinsics: (3, 3).
            width, height: image size.
            rng: random state for the per-view camera effects (None: no jitter, no noise).
            camera: the photometric camera model (None: defaults).
        Returns:
            rgb (H, W, 3) float32 in [0, 1] and depth (H, W) float32 (0 = no surface).
        """
        w = self.world
        camera = camera or CameraModel()
        o, d = self.rays(extrinsics, intrinsics, width, height)
        hit = self.cast(o, d)
        prim = hit["primID"]
        valid = prim >= 0
        t = np.where(valid, hit["tfar"], 0).astype(np.float32)
        radiance = self._background(d).astype(np.float32)
        idx = np.nonzero(valid)[0]
        if len(idx):
            pixel_angle = 1.0 / float(np.asarray(intrinsics)[0, 0])
            radiance[idx] = self._shade(o, d[idx], t[idx], prim[idx], hit["u"][idx], hit["v"][idx], hit["Ng"][idx],
                                        pixel_angle)
        img = radiance.reshape(height, width, 3)
        img = _camera_response(img, rng, camera, valid.reshape(height, width) if camera.meter_surface else None)
        return img, t.reshape(height, width)

    def _background(self, d: np.ndarray) -> np.ndarray:
        w = self.world
        dn = d / np.linalg.norm(d, axis=1, keepdims=True)
        if w.sky:
            up = np.clip(dn[:, 2], -0.2, 1)[:, None]
            horizon = np.array([0.75, 0.82, 0.92], np.float32)
            zenith = np.array([0.25, 0.45, 0.85], np.float32)
            sky = horizon + (zenith - horizon) * np.sqrt(np.clip(up, 0, 1))
            plane = dn[:, :2] / np.clip(dn[:, 2:3], 0.05, None) * 1.5
            clouds = fbm(np.concatenate([plane, np.zeros_like(plane[:, :1])], 1).astype(np.float32), 4, 77)
            c = np.clip((clouds - 0.45) * 3, 0, 1)[:, None]
            return (sky * (1 - c) + 0.95 * c) * w.background
        g = 0.8 + 0.2 * np.clip(-dn[:, 1:2], -1, 1)
        return np.broadcast_to(w.background, d.shape) * g

    def _shade(self, origin, d, t, prim, u, v, ng, pixel_angle: float) -> np.ndarray:
        """Radiance (M, 3) at M hits: solid textures, ambient, point/sun lights with shadows, gloss."""
        w = self.world
        p = (origin[None].astype(np.float32) + d * t[:, None]).astype(np.float32)
        cn = w.corner_normals[prim]
        n = (1 - u - v)[:, None] * cn[:, 0] + u[:, None] * cn[:, 1] + v[:, None] * cn[:, 2]
        n *= (1 / np.sqrt(_dot(n, n)).clip(1e-9))[:, None]
        dn = d * (1 / np.sqrt(_dot(d, d)))[:, None]
        n *= np.where(_dot(n, dn) > 0, -1, 1).astype(np.float32)[:, None]
        g = ng * np.where(_dot(ng, dn) > 0, -1, 1).astype(np.float32)[:, None]
        g *= (1 / np.sqrt(_dot(g, g)).clip(1e-9))[:, None]
        ray_len = t * np.sqrt(_dot(d, d))
        footprint = (ray_len * pixel_angle / np.clip(-_dot(n, dn), 0.2, 1)).astype(np.float32)
        mats = w.face_material[prim]
        order = np.argsort(mats, kind="stable")
        sm = mats[order]
        starts = np.flatnonzero(np.r_[True, sm[1:] != sm[:-1]])
        ends = np.r_[starts[1:], len(sm)]
        ps, ns, fs = p[order], n[order], footprint[order]
        alb_s = np.empty((len(p), 3), np.float32)
        spec_s = np.zeros(len(p), np.float32)
        emit_s = np.zeros(len(p), np.float32)
        for a, b in zip(starts, ends):
            m = w.materials[sm[a]]
            alb_s[a:b] = albedo(m, ps[a:b], ns[a:b], fs[a:b])
            spec_s[a:b] = m.specular
            emit_s[a:b] = m.emission
        alb = np.empty_like(alb_s)
        alb[order] = alb_s
        spec = np.empty_like(spec_s)
        spec[order] = spec_s
        emit = np.empty_like(emit_s)
        emit[order] = emit_s
        light = w.ambient.astype(np.float32)[None] * (0.8 + 0.2 * n[:, 2:3])
        glossy = np.flatnonzero(spec > 0)
        highlight = np.zeros(len(glossy), np.float32)
        for L in w.lights:
            if L.position is not None:
                vec = L.position.astype(np.float32)[None] - p
                dist = np.sqrt(_dot(vec, vec))
                ldir = vec * (1 / dist)[:, None]
                atten = 1.0 / (1.0 + (dist / L.falloff) ** 2)
            else:
                ldir = np.broadcast_to((L.direction / np.linalg.norm(L.direction)).astype(np.float32), p.shape)
                dist = np.full(len(p), 1e4, np.float32)
                atten = np.ones(len(p), np.float32)
            ndl = np.clip(_dot(n, ldir), 0, None)
            if L.region is not None:
                ndl[~((p >= L.region[0]) & (p <= L.region[1])).all(1)] = 0.0
            if L.shadows:
                li = np.flatnonzero(ndl > 0)
                eps = 1e-3 * (1 + t[li])
                occ = self.occluded(p[li] + g[li] * eps[:, None], ldir[li], dist[li] - 2 * eps)
                ndl[li[occ]] = 0.0
            light += (ndl * atten)[:, None] * L.color.astype(np.float32)[None]
            if len(glossy):
                h = ldir[glossy] - dn[glossy]
                h *= (1 / np.sqrt(_dot(h, h)).clip(1e-9))[:, None]
                highlight += (np.clip(_dot(n[glossy], h), 0, 1) ** 40 * ndl[glossy] * atten[glossy]
                              * np.float32(L.color.mean()))
        out = alb * (light + emit[:, None])
        out[glossy] += (spec[glossy] * highlight)[:, None]
        return out


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise dot product of (M, 3) arrays."""
    return np.einsum("ij,ij->i", a, b)


def _camera_response(img: np.ndarray, rng: np.random.Generator | None, cam: CameraModel,
                     metered: np.ndarray | None = None) -> np.ndarray:
    """Linear radiance (H, W, 3) -> display RGB in [0, 1] with the per-view camera effects.

    ``metered``: (H, W) bool, the pixels auto-exposure looks at (None or none set: all of them).
    """
    import cv2

    h, w, _ = img.shape
    lum = img.mean(-1)
    if metered is not None and metered.any():
        lum = lum[metered]
    gain = 0.22 / max(float(np.percentile(lum, 60)), 1e-4)
    wb = np.ones(3, np.float32)
    if rng is not None:
        gain *= float(np.exp(rng.normal(0, cam.exposure_jitter)))
        wb = np.exp(rng.normal(0, cam.white_balance_jitter, 3)).astype(np.float32)
    ys, xs = np.mgrid[0:h, 0:w]
    r2 = ((xs - w / 2) ** 2 + (ys - h / 2) ** 2) / ((w / 2) ** 2 + (h / 2) ** 2)
    out = img * (gain * wb)[None, None] * (1 - cam.vignetting * r2)[..., None].astype(np.float32)
    out = out / (1 + 0.25 * out)  # soft shoulder before clipping
    out = np.clip(out * 1.25, 0, 1) ** (1 / 2.2)
    if cam.blur_sigma > 0:
        out = cv2.GaussianBlur(out, (0, 0), cam.blur_sigma)
    if rng is not None and cam.noise_std > 0:
        out = out + rng.normal(0, 1, out.shape).astype(np.float32) * cam.noise_std * np.sqrt(out + 0.05)
    return np.clip(out, 0, 1).astype(np.float32)
