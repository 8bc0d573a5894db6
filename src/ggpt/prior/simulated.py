"""Prior backend ``simulated``: a feed-forward prediction with VGGT-like errors, made from ground truth.

Starting from ground-truth depth and cameras, every view gets
- a camera error: rotation, centre and focal length (per view);
- a depth error: lost fine detail (blur), smoothing and flying depth across discontinuities, a
  smooth low-frequency distortion, a per-view scale and per-pixel noise;
then the points are unprojected from the erroneous depth with the erroneous camera (so points and
cameras are mutually consistent, as VGGT's are) and the whole scene is moved into a random
similarity frame (no metric scale). Confidence is lower at depth edges, far away, on weak texture
and where the ground truth had no surface.

All error magnitudes live in ``SimulatedProfile``; ``SimulatedProfile.zero()`` reproduces the
ground-truth points exactly up to the similarity. Named profiles: ``vggt`` (default, calibrated to
VGGT's point AUC on ScanNet++/ETH3D), ``pi3`` (smaller errors), ``mapanything`` (stronger per-view
scale drift).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import torch
from torch import Tensor

from ggpt.geometry.align import Sim3
from ggpt.geometry.camera import depth_to_world
from ggpt.geometry.rotation import axis_angle_to_matrix
from ggpt.types import Cameras, GroundTruth, Prior, Scene

REFERENCE_WIDTH = 518  # pixel magnitudes below are at this width and scale with the image


@dataclass
class SimulatedProfile:
    """Error magnitudes of the simulated prior (all standard deviations unless said otherwise).

    Attributes:
        rotation_deg: per-view camera rotation error (degrees, norm of the axis-angle error).
        translation: per-view camera-centre error (fraction of the median ground-truth depth).
        focal: per-view focal-length error (log).
        depth_scale: per-view depth scale (log).
        distortion: smooth low-frequency depth distortion (log depth).
        distortion_cells: spatial frequency of the distortion (control cells across the image width).
        detail_px: lost fine detail: Gaussian blur of the whole depth map (pixels at width 518).
        edge_px: smoothing across depth discontinuities, which makes flying depth (pixels at width 518).
        noise: per-pixel depth noise (log).
        difficulty: std of a per-sequence log multiplier on every error above (easy and hard scenes).
        tail_dof: degrees of freedom of the Student-t that draws per-view camera errors (heavy tails;
            0 for Gaussian).
        conf_edge, conf_far, conf_texture: how strongly confidence drops at edges, with distance and
            on weak texture (shape of the confidence, not an error of the points).
        random_frame: move the scene into a random similarity frame (else VGGT's frame: first camera
            at the origin, mean point distance 1).
    """

    rotation_deg: float = 0.0
    translation: float = 0.0
    focal: float = 0.0
    depth_scale: float = 0.0
    distortion: float = 0.0
    distortion_cells: float = 3.0
    detail_px: float = 0.0
    edge_px: float = 0.0
    noise: float = 0.0
    difficulty: float = 0.0
    tail_dof: float = 0.0
    conf_edge: float = 2.0
    conf_far: float = 1.0
    conf_texture: float = 1.0
    random_frame: bool = True

    @classmethod
    def zero(cls) -> "SimulatedProfile":
        """No error at all: the prior is the ground truth in a random similarity frame."""
        return cls()

    def scaled(self, factor: float) -> "SimulatedProfile":
        """Every error magnitude multiplied by ``factor`` (for calibration sweeps)."""
        keys = ("rotation_deg", "translation", "focal", "depth_scale", "distortion", "detail_px", "edge_px", "noise")
        return replace(self, **{k: getattr(self, k) * factor for k in keys})


PROFILES: dict[str, SimulatedProfile] = {
    # calibrated on the indoor 8-view benchmark split to VGGT's point AUC@5/10 on ScanNet++ / ETH3D
    "vggt": SimulatedProfile(rotation_deg=1.45, translation=0.024, focal=0.0145, depth_scale=0.0145, distortion=0.018,
                             detail_px=1.2, edge_px=5.5, noise=0.0024, difficulty=0.3, tail_dof=2.5),
    "pi3": SimulatedProfile(rotation_deg=0.3, translation=0.005, focal=0.006, depth_scale=0.005, distortion=0.008,
                            detail_px=1.0, edge_px=2.5, noise=0.002, difficulty=0.3, tail_dof=3.0),
    "mapanything": SimulatedProfile(rotation_deg=0.35, translation=0.006, focal=0.008, depth_scale=0.035,
                                    distortion=0.01, detail_px=1.5, edge_px=3.5, noise=0.003, difficulty=0.35,
                                    tail_dof=3.0),
}


def get_profile(profile: str | SimulatedProfile) -> SimulatedProfile:
    if isinstance(profile, SimulatedProfile):
        return profile
    if profile not in PROFILES:
        raise ValueError(f"unknown simulated-prior profile {profile!r}; expected one of {sorted(PROFILES)}")
    return PROFILES[profile]


def fill_depth(depth: np.ndarray, far_background: bool = False) -> np.ndarray:
    """(H, W) depth with holes (0 / non-finite) filled by the nearest valid depth.

    With ``far_background`` (sky, studio backdrop), holes get at least 1.5x the 95th percentile of
    the valid depth instead, as a feed-forward model puts the background far away.
    """
    from scipy.ndimage import distance_transform_edt

    valid = np.isfinite(depth) & (depth > 0)
    if valid.all():
        return depth.astype(np.float32)
    if not valid.any():
        raise ValueError("fill_depth: the depth map has no valid pixel")
    idx = distance_transform_edt(~valid, return_distances=False, return_indices=True)
    out = depth[idx[0], idx[1]].astype(np.float32)
    if far_background:
        far = 1.5 * float(np.percentile(depth[valid], 95))
        out = np.where(valid, out, np.maximum(out, far))
    return out


def _blur(a: np.ndarray, sigma: float) -> np.ndarray:
    import cv2

    if sigma <= 0:
        return a
    return cv2.GaussianBlur(a, (0, 0), sigma, borderType=cv2.BORDER_REFLECT)


def _smooth_field(rng: np.random.Generator, h: int, w: int, cells: float) -> np.ndarray:
    """Unit-std random field varying over about ``cells`` control cells across the width."""
    import cv2

    cw = max(2, int(round(cells)) + 1)
    ch = max(2, int(round(cells * h / w)) + 1)
    grid = rng.normal(size=(ch, cw)).astype(np.float32)
    f = cv2.resize(grid, (w, h), interpolation=cv2.INTER_CUBIC)
    return (f - f.mean()) / max(float(f.std()), 1e-6)


def _distort_depth(depth: np.ndarray, prof: SimulatedProfile, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Erroneous depth (H, W) and an edge map (H, W) in [0, 1] for confidence."""
    h, w = depth.shape
    px = w / REFERENCE_WIDTH
    logd = np.log(depth)
    gy, gx = np.gradient(logd)
    edges = (np.hypot(gx, gy) > 0.05).astype(np.float32)
    edge_w = np.clip(_blur(edges, max(prof.edge_px * px, 1.0)) * 3, 0, 1)
    d = np.exp(_blur(logd, prof.detail_px * px)) if prof.detail_px > 0 else depth
    if prof.edge_px > 0:
        flying = _blur(depth, prof.edge_px * px)  # averaging depth (not log) puts points between surfaces
        d = (1 - edge_w) * d + edge_w * flying
    logd2 = np.log(np.clip(d, 1e-6, None))
    if prof.distortion > 0:
        logd2 = logd2 + prof.distortion * _smooth_field(rng, h, w, prof.distortion_cells)
    if prof.depth_scale > 0:
        logd2 = logd2 + prof.depth_scale * rng.normal()
    if prof.noise > 0:
        n = _blur(rng.normal(size=(h, w)).astype(np.float32), 0.7 * px)
        logd2 = logd2 + prof.noise * n / max(float(n.std()), 1e-6)
    return np.exp(logd2).astype(np.float32), edge_w.astype(np.float32)


def _draw(rng: np.random.Generator, shape, dof: float) -> np.ndarray:
    """Unit-variance Gaussian, or Student-t with ``dof`` > 2 degrees of freedom rescaled to unit variance."""
    if dof <= 0:
        return rng.normal(size=shape)
    return rng.standard_t(dof, size=shape) * np.sqrt((dof - 2) / dof)


def _perturb_cameras(cams: Cameras, prof: SimulatedProfile, scene_scale: float, rng: np.random.Generator) -> Cameras:
    n = len(cams)
    E = cams.extrinsics.double().clone()
    K = cams.intrinsics.double().clone()
    if prof.rotation_deg > 0:
        omega = torch.from_numpy(_draw(rng, (n, 3), prof.tail_dof) / np.sqrt(3) * np.deg2rad(prof.rotation_deg))
        E[:, :3, :3] = axis_angle_to_matrix(omega) @ E[:, :3, :3]
    centers = cams.centers.double()
    if prof.translation > 0:
        step = _draw(rng, (n, 3), prof.tail_dof) / np.sqrt(3) * prof.translation * scene_scale
        centers = centers + torch.from_numpy(step)
    E[:, :3, 3] = -(E[:, :3, :3] @ centers[..., None])[..., 0]
    if prof.focal > 0:
        f = torch.from_numpy(np.exp(rng.normal(size=n) * prof.focal))
        K[:, 0, 0] *= f
        K[:, 1, 1] *= f
    return Cameras(E.float(), K.float(), cams.width, cams.height)


def _confidence(depth: np.ndarray, edge_w: np.ndarray, valid: np.ndarray, image: np.ndarray | None,
                prof: SimulatedProfile) -> np.ndarray:
    h, w = depth.shape
    px = w / REFERENCE_WIDTH
    score = np.exp(-prof.conf_edge * np.clip(_blur(edge_w, 3 * px) * 2, 0, 1))
    med = float(np.median(depth[valid])) if valid.any() else float(np.median(depth))
    score *= np.exp(-prof.conf_far * np.clip(depth / med - 1, 0, None))
    if image is not None:
        gray = image.mean(-1).astype(np.float32)
        gy, gx = np.gradient(_blur(gray, 1.0 * px))
        g = _blur(np.hypot(gx, gy), 4 * px)
        tex = g / (g + 0.01)
        score *= np.exp(-prof.conf_texture * (1 - tex))
    score = np.where(valid, score, 0.02 * score)
    return (1 + 20 * score).astype(np.float32)


def _random_similarity(points: Tensor, centers: Tensor, rng: np.random.Generator, random_frame: bool,
                       first_w2c: Tensor) -> Sim3:
    """The similarity that moves the prior into its output frame."""
    if random_frame:
        R = axis_angle_to_matrix(torch.from_numpy(rng.normal(size=3) * 2.0)).float()
        spread = float((points - points.mean(0)).norm(dim=-1).mean())
        s = float(np.exp(rng.uniform(np.log(0.3), np.log(3.0)))) / max(spread, 1e-9)
        t = torch.from_numpy(rng.normal(size=3)).float() - s * R @ centers.mean(0)
        return Sim3(s, R, t)
    R = first_w2c[:3, :3].float()
    t = first_w2c[:3, 3].float()
    pts_cam = points @ R.T + t
    s = 1.0 / max(float(pts_cam.norm(dim=-1).mean()), 1e-9)
    return Sim3(s, R, s * t)


def simulate_prior(gt: GroundTruth, images: Tensor | None = None, profile: str | SimulatedProfile = "vggt",
                   seed: int = 0, fill: Tensor | None = None, far_background: bool = True) -> Prior:
    """A simulated feed-forward prior for a scene with ground truth.

    Args:
        gt: metric ground truth (depths (N, H, W), cameras).
        images: (N, H, W, 3) in [0, 1], for texture-dependent confidence (None: ignore texture).
        profile: a profile name from ``PROFILES`` or a ``SimulatedProfile``.
        seed: the random state; the same seed gives the same prior.
        fill: (N, H, W) complete depth to build the prior from where ``gt`` has holes (e.g. an
            inpainted real depth); None fills holes from ``gt`` (see ``far_background``).
        far_background: holes are background (sky, backdrop): put them far away, not at the nearest
            surface (used only when ``fill`` is None).
    Returns:
        the prior: points (N, H, W, 3) and cameras in a random similarity frame, conf (N, H, W) >= 1.
    """
    prof = get_profile(profile)
    rng = np.random.default_rng(seed)
    if prof.difficulty > 0:
        prof = prof.scaled(float(np.exp(rng.normal() * prof.difficulty)))
    n, h, w = gt.depths.shape
    valid = gt.valid.numpy()
    depths = gt.depths.numpy()
    if fill is None:
        full = np.stack([fill_depth(depths[i], far_background) for i in range(n)])
    else:
        full = np.where(valid, depths, fill.numpy()).astype(np.float32)
        if not (np.isfinite(full) & (full > 0)).all():
            raise ValueError("simulate_prior: `fill` must be a positive, finite depth wherever gt has no depth")
    scene_scale = float(np.median(depths[valid])) if valid.any() else float(np.median(full))
    pred_depth, conf = np.empty_like(full), np.empty_like(full)
    for i in range(n):
        pred_depth[i], edge_w = _distort_depth(full[i], prof, rng)
        img = images[i].numpy() if images is not None else None
        conf[i] = _confidence(full[i], edge_w, valid[i], img, prof)
    cams = _perturb_cameras(gt.cameras, prof, scene_scale, rng)
    points = depth_to_world(torch.from_numpy(pred_depth).double(), cams.extrinsics.double(),
                            cams.intrinsics.double()).float()
    sim = _random_similarity(points.reshape(-1, 3)[torch.from_numpy(valid).reshape(-1)] if valid.any()
                             else points.reshape(-1, 3), cams.centers, rng, prof.random_frame, cams.extrinsics[0])
    points = _apply(sim, points)
    ext = sim.transform_extrinsics(cams.extrinsics.double()).float()
    return Prior(points, torch.from_numpy(conf), Cameras(ext, cams.intrinsics, w, h), source="simulated")


def _apply(sim: Sim3, points: Tensor) -> Tensor:
    """Similarity in float64 (keeps the zero-error prior exact to float32 precision)."""
    return (sim.scale * points.double() @ sim.R.double().T + sim.t.double()).float()


def unproject_prior_depth(prior: Prior) -> Tensor:
    """(N, H, W) z-depth of the prior's points in the prior's own cameras (its implied depth maps)."""
    E = prior.cameras.extrinsics
    cam = prior.points @ E[:, None, :3, :3].transpose(-1, -2) + E[:, None, None, :3, 3]
    return cam[..., 2]


def predict(scene: Scene, profile: str | SimulatedProfile = "vggt", seed: int = 0, device: str = "cpu",
            intrinsics=None) -> Prior:
    """The ``simulated`` prior backend: a prior for a scene that has ground truth (see ``simulate_prior``);
    ``device`` and ``intrinsics`` are accepted like every backend's and ignored."""
    if scene.gt is None:
        raise ValueError(f"prior backend 'simulated' needs ground truth (depths/, extrinsics.npy, intrinsics.npy) "
                         f"in {scene.root or 'the scene'}")
    return simulate_prior(scene.gt, scene.views.images, profile, seed)
