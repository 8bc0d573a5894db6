"""The known world every fake prior model "sees": a tilted camera rig looking at the plane z = PLANE_Z.

The fakes ignore the pixels they are given and return the exact geometry of this world at the
resolution they are called with, each in its package's own output convention; a test then checks
that an adapter turns it into ggpt's convention (known cameras, points on the plane).
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial.transform import Rotation

PLANE_Z = 4.0  # world plane z = PLANE_Z
FOCAL = 0.9  # fx = fy = FOCAL * width, at any resolution
CALLS: list[dict] = []  # what each fake call saw (device, sizes, intrinsics), for the tests


def rotations(n: int) -> np.ndarray:
    """(n, 3, 3) world-to-camera rotations: each camera pitched and rolled by tens of degrees."""
    eul = np.stack([np.linspace(-18, 22, n), np.linspace(10, -15, n), np.linspace(-8, 12, n)], 1)
    return Rotation.from_euler("xyz", eul, degrees=True).as_matrix()


def centers(n: int) -> np.ndarray:
    """(n, 3) camera centres in front of the plane."""
    return np.stack([np.linspace(-0.6, 0.7, n), np.linspace(0.3, -0.4, n), np.linspace(0.0, 0.5, n)], 1)


def extrinsics(n: int) -> np.ndarray:
    """(n, 4, 4) world-to-camera."""
    R, C = rotations(n), centers(n)
    E = np.tile(np.eye(4), (n, 1, 1))
    E[:, :3, :3] = R
    E[:, :3, 3] = -np.einsum("nij,nj->ni", R, C)
    return E


def intrinsics(n: int, width: int, height: int, cx: float, cy: float) -> np.ndarray:
    """(n, 3, 3) with focal FOCAL * width and the given principal point."""
    K = np.tile(np.eye(3), (n, 1, 1))
    K[:, 0, 0] = K[:, 1, 1] = FOCAL * width
    K[:, 0, 2], K[:, 1, 2] = cx, cy
    return K


def depth(E: np.ndarray, K: np.ndarray, height: int, width: int) -> np.ndarray:
    """(n, h, w) z-depth of the plane on the pixel grid (pixel centre (0, 0) top-left)."""
    ys, xs = np.mgrid[0:height, 0:width].astype(np.float64)
    pix = np.stack([xs, ys, np.ones_like(xs)], -1)  # (h, w, 3)
    out = []
    for Ei, Ki in zip(E, K):
        R, t = Ei[:3, :3], Ei[:3, 3]
        C = -R.T @ t
        rays = pix @ np.linalg.inv(Ki).T @ R  # world directions of rays with camera z = 1
        out.append((PLANE_Z - C[2]) / rays[..., 2])
    return np.stack(out)


def local_points(E, K, height, width) -> np.ndarray:
    """(n, h, w, 3) camera-frame points of the plane."""
    z = depth(E, K, height, width)
    ys, xs = np.mgrid[0:height, 0:width].astype(np.float64)
    pix = np.stack([xs, ys, np.ones_like(xs)], -1)
    return np.stack([z[i, ..., None] * (pix @ np.linalg.inv(K[i]).T) for i in range(len(E))])


def record(**info) -> None:
    CALLS.append(info)


def as_tensor(a: np.ndarray, device) -> torch.Tensor:
    return torch.as_tensor(a, dtype=torch.float32, device=device)
