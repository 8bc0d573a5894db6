"""Real RGB-D sequences with poses (like ``hololens-000``) into scene folders of N-view windows.

Input layout: ``images/*.png|jpg``, ``depth/*.png`` (uint16 millimetres, 0 = no measurement, same
sorted order), ``poses.txt`` (one row-major 4x4 camera-to-world matrix per line) and ``K.txt`` (3x3).
Images are resized to the working width with the intrinsics adjusted; depth is resized by nearest
neighbour. The simulated prior is built from the depth with its holes filled; the ground truth keeps
only the measured pixels.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from ggpt.geometry.camera import invert_extrinsics, scale_intrinsics
from ggpt.io.images import WORKING_WIDTH, list_images, read_image, working_size
from ggpt.prior.simulated import PROFILES, fill_depth, simulate_prior
from ggpt.synth.generate import Sequence, hash_seed, write_sequence
from ggpt.types import Cameras, GroundTruth, Scene, ValidationError, Views


def read_rgbd(root: str | Path) -> tuple[list[Path], list[Path], np.ndarray, np.ndarray]:
    """Image paths, depth paths, (T, 4, 4) camera-to-world poses and the (3, 3) intrinsics."""
    root = Path(root)
    for name in ("images", "depth", "poses.txt", "K.txt"):
        if not (root / name).exists():
            raise FileNotFoundError(f"RGB-D sequence {root}: missing {name} (expected images/, depth/, poses.txt, K.txt)")
    images = list_images(root / "images")
    depths = sorted((root / "depth").glob("*.png"))
    poses = np.loadtxt(root / "poses.txt", dtype=np.float64).reshape(-1, 4, 4)
    K = np.loadtxt(root / "K.txt", dtype=np.float64).reshape(3, 3)
    if not (len(images) == len(depths) == len(poses)):
        raise ValidationError(f"RGB-D sequence {root}: {len(images)} images, {len(depths)} depth maps and "
                              f"{len(poses)} poses; expected the same number of each")
    return images, depths, poses, K


def _read_depth_mm(path: Path, width: int, height: int) -> np.ndarray:
    from PIL import Image

    with Image.open(path) as im:
        d = np.asarray(im).astype(np.float32) / 1000.0
    if d.ndim != 2:
        raise ValidationError(f"depth {path}: shape {d.shape}; expected a single-channel uint16 PNG in millimetres")
    ys = np.clip(((np.arange(height) + 0.5) * d.shape[0] / height).astype(int), 0, d.shape[0] - 1)
    xs = np.clip(((np.arange(width) + 0.5) * d.shape[1] / width).astype(int), 0, d.shape[1] - 1)
    return d[ys][:, xs]


def load_window(root: str | Path, frames: list[int], width: int = WORKING_WIDTH) -> tuple[Views, GroundTruth, torch.Tensor]:
    """Views, metric ground truth and a hole-filled depth (for the prior) of some frames."""
    images, depth_paths, poses, K = read_rgbd(root)
    arrs, sizes = [], []
    for f in frames:
        a, size = read_image(images[f], width)
        arrs.append(a)
        sizes.append(size)
    ow, oh = sizes[0]
    w, h = working_size(ow, oh, width)
    depth = np.stack([_read_depth_mm(depth_paths[f], w, h) for f in frames])
    Kw = scale_intrinsics(torch.tensor(K, dtype=torch.float32), w / ow, h / oh)
    ext = invert_extrinsics(torch.tensor(poses[frames], dtype=torch.float64)).float()
    cams = Cameras(ext, Kw.expand(len(frames), 3, 3).clone(), w, h, source=str(root))
    gt = GroundTruth(torch.from_numpy(depth), cams)
    filled = torch.from_numpy(np.stack([fill_depth(d) for d in depth]))
    views = Views(torch.from_numpy(np.stack(arrs)), [images[f].stem for f in frames], sizes)
    return views, gt, filled


def window_starts(total: int, num_views: int, stride: int, count: int) -> list[int]:
    """``count`` evenly spaced first frames of windows of ``num_views`` frames ``stride`` apart."""
    last = total - (num_views - 1) * stride - 1
    if last < 0:
        raise ValueError(f"a window of {num_views} frames {stride} apart needs {(num_views - 1) * stride + 1} frames; "
                         f"the sequence has {total}")
    return sorted(set(int(round(x)) for x in np.linspace(0, last, count)))


def dev_window_starts(total: int, num_views: int, stride: int, count: int) -> list[int]:
    """First frames of windows that share no frame with the evaluation's ``window_starts`` windows.

    One window in the middle of each gap between two evaluation windows that is long enough for it,
    at most ``count`` (with 125 frames and 8-view windows: 7 windows, frames 8-15, 25-32, ...). The
    tuning split must not see the frames it is later measured on.
    """
    span = (num_views - 1) * stride + 1
    bench = window_starts(total, num_views, stride, count)
    free_from = [0] + [s + span for s in bench]  # first frame of each gap
    free_to = bench + [total]  # first frame after it
    out = [lo + (hi - lo - span) // 2 for lo, hi in zip(free_from, free_to) if hi - lo >= span]
    return out[:count]


def import_sequence(root: str | Path, out: str | Path, num_views: int, stride: int = 1, count: int = 8,
                    profiles: tuple[str, ...] = tuple(PROFILES), width: int = WORKING_WIDTH) -> list[Path]:
    """Write ``count`` windows of an RGB-D sequence as scene folders ``out/<first frame>`` with priors."""
    images, _, _, _ = read_rgbd(root)
    written = []
    for start in window_starts(len(images), num_views, stride, count):
        frames = [start + k * stride for k in range(num_views)]
        views, gt, filled = load_window(root, frames, width)
        seed = hash_seed("import", Path(root).name, num_views, stride, start)
        priors = {p: simulate_prior(gt, views.images, p, seed=hash_seed(seed, p), fill=filled) for p in profiles}
        seq = Sequence(Scene(views, gt, priors.get("vggt")), priors, "real", seed)
        written.append(write_sequence(seq, Path(out) / f"{start:05d}",
                                      meta={"source": str(root), "frames": frames}))
    return written
