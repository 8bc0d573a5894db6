"""COLMAP models through pycolmap, at the original image resolution.

ggpt puts the top-left pixel centre at (0, 0); COLMAP puts it at (0.5, 0.5). The shift is
applied here and nowhere else. Works with pycolmap 3.12 (rig/frame API) and 4.x; the older
``Image(cam_from_world=...)`` API of 3.11 is used when the trivial-rig helpers are missing.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from ggpt.geometry.camera import scale_intrinsics
from ggpt.types import Cameras

COLMAP_PIXEL_SHIFT = 0.5


def rigid3d(extrinsic: np.ndarray):
    """A pycolmap Rigid3d from a (4, 4) or (3, 4) world-to-camera matrix."""
    import pycolmap

    return pycolmap.Rigid3d(np.asarray(extrinsic, dtype=np.float64)[:3, :4])


def cam_from_world(image) -> np.ndarray:
    """(4, 4) world-to-camera matrix of a pycolmap Image (property in 3.11, method from 3.12)."""
    pose = image.cam_from_world() if callable(image.cam_from_world) else image.cam_from_world
    out = np.eye(4)
    out[:3] = pose.matrix()
    return out


def colmap_camera(K: np.ndarray, width: int, height: int, camera_id: int, model: str = "PINHOLE"):
    """A pycolmap Camera from ggpt intrinsics (pixel centre 0) at ``width`` x ``height``."""
    import pycolmap

    fx, fy = float(K[0, 0]), float(K[1, 1])
    cx, cy = float(K[0, 2]) + COLMAP_PIXEL_SHIFT, float(K[1, 2]) + COLMAP_PIXEL_SHIFT
    if model == "PINHOLE":
        params = [fx, fy, cx, cy]
    elif model == "SIMPLE_PINHOLE":
        params = [0.5 * (fx + fy), cx, cy]
    else:
        raise ValueError(f"unsupported camera model {model}; expected PINHOLE or SIMPLE_PINHOLE")
    return pycolmap.Camera(model=model, width=int(width), height=int(height), params=params, camera_id=camera_id)


def intrinsics_from_colmap(camera) -> np.ndarray:
    """(3, 3) ggpt intrinsics (pixel centre 0) of a pycolmap Camera."""
    K = np.asarray(camera.calibration_matrix(), dtype=np.float64).copy()
    K[0, 2] -= COLMAP_PIXEL_SHIFT
    K[1, 2] -= COLMAP_PIXEL_SHIFT
    return K


def add_camera_and_image(rec, camera, name: str, image_id: int, extrinsic: np.ndarray,
                         keypoints: np.ndarray | None = None) -> None:
    """Add a camera (if new) and a posed image to a pycolmap Reconstruction, either API."""
    import pycolmap

    kp = np.zeros((0, 2)) if keypoints is None else np.asarray(keypoints, dtype=np.float64)
    new_api = hasattr(rec, "add_camera_with_trivial_rig")
    if not rec.exists_camera(camera.camera_id):
        rec.add_camera_with_trivial_rig(camera) if new_api else rec.add_camera(camera)
    if new_api:
        img = pycolmap.Image(name=name, keypoints=kp, camera_id=camera.camera_id, image_id=image_id)
        rec.add_image_with_trivial_frame(img, rigid3d(extrinsic))
    else:
        img = pycolmap.Image(name=name, keypoints=kp, camera_id=camera.camera_id, image_id=image_id,
                             cam_from_world=rigid3d(extrinsic))
        rec.add_image(img)
        rec.register_image(image_id)


def to_reconstruction(cameras: Cameras, names: list[str], sizes: list[tuple[int, int]] | None = None,
                      points: torch.Tensor | None = None, colors: torch.Tensor | None = None,
                      obs_point: torch.Tensor | None = None, obs_view: torch.Tensor | None = None,
                      obs_pixel: torch.Tensor | None = None, model: str = "PINHOLE"):
    """Build a pycolmap Reconstruction, one camera per view, at the original sizes.

    Args:
        cameras: working-resolution cameras.
        names: image file names (as written in images.bin).
        sizes: original (width, height) per view; None keeps the working size.
        points: (M, 3) optional 3D points; colors (M, 3) in [0, 1].
        obs_point, obs_view, obs_pixel: (K,), (K,), (K, 2) observations at working resolution.
    """
    import pycolmap

    n = len(cameras)
    sizes = sizes or [(cameras.width, cameras.height)] * n
    rec = pycolmap.Reconstruction()
    scales = [(s[0] / cameras.width, s[1] / cameras.height) for s in sizes]
    keypoints: list[np.ndarray] = [np.zeros((0, 2))] * n
    if points is not None and obs_view is not None:
        ov, opx = obs_view.numpy(), obs_pixel.double().numpy()
        keypoints = []
        for i in range(n):
            sx, sy = scales[i]
            px = opx[ov == i]
            keypoints.append(np.stack([(px[:, 0] + 0.5) * sx, (px[:, 1] + 0.5) * sy], axis=1))
    for i in range(n):
        K = scale_intrinsics(cameras.intrinsics[i].double(), *scales[i]).numpy()
        cam = colmap_camera(K, sizes[i][0], sizes[i][1], camera_id=i + 1, model=model)
        add_camera_and_image(rec, cam, names[i], i + 1, cameras.extrinsics[i].double().numpy(), keypoints[i])
    if points is not None and obs_view is not None:
        _add_points(rec, points, colors, obs_point.numpy(), obs_view.numpy(), n)
    return rec


def _add_points(rec, points, colors, op: np.ndarray, ov: np.ndarray, n: int) -> None:
    import pycolmap

    pts = points.double().numpy()
    cols = np.zeros((len(pts), 3), np.uint8) if colors is None else (colors.numpy().clip(0, 1) * 255 + 0.5).astype(np.uint8)
    # the k-th observation of view i is keypoint k of image i (same order as in to_reconstruction)
    kp_index = np.zeros(len(op), np.int64)
    for i in range(n):
        sel = np.nonzero(ov == i)[0]
        kp_index[sel] = np.arange(len(sel))
    order = np.argsort(op, kind="stable")
    bounds = np.searchsorted(op[order], np.arange(len(pts) + 1))
    for j in range(len(pts)):
        obs = order[bounds[j]:bounds[j + 1]]
        if len(obs) < 2:
            continue
        track = pycolmap.Track()
        for o in obs:
            track.add_element(int(ov[o]) + 1, int(kp_index[o]))
        rec.add_point3D(pts[j], track, cols[j])


def write_colmap(path: str | Path, cameras: Cameras, names: list[str], sizes: list[tuple[int, int]] | None = None,
                 points=None, colors=None, obs_point=None, obs_view=None, obs_pixel=None, text: bool = False) -> Path:
    """Write a COLMAP model (cameras, images, points3D) to the folder ``path``."""
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    rec = to_reconstruction(cameras, names, sizes, points, colors, obs_point, obs_view, obs_pixel)
    rec.write_text(str(path)) if text else rec.write(str(path))
    return path


def read_colmap(path: str | Path, width: int | None = None) -> tuple[Cameras, list[str]]:
    """Read a COLMAP model's poses and intrinsics (sorted by image name), optionally rescaled to ``width``."""
    import pycolmap

    rec = pycolmap.Reconstruction(str(path))
    images = sorted(rec.images.values(), key=lambda im: im.name)
    if not images:
        raise ValueError(f"COLMAP model {path}: no images")
    ext = np.stack([cam_from_world(im) for im in images])
    Ks, sizes = [], []
    for im in images:
        cam = rec.cameras[im.camera_id]
        Ks.append(intrinsics_from_colmap(cam))
        sizes.append((cam.width, cam.height))
    w0, h0 = sizes[0]
    K = torch.from_numpy(np.stack(Ks)).float()
    cams = Cameras(torch.from_numpy(ext).float(), K, w0, h0, source=str(path))
    if width is not None:
        cams = cams.scaled(width, int(round(h0 * width / w0)))
    return cams, [im.name for im in images]
