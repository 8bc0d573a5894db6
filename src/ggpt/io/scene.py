"""Scene folders (DESIGN section 3, the official GGPT custom-eval layout).

```
scene/
  images/000000.jpg|png      RGB
  depths/000000.npy          (H, W) float metres, 0 or non-finite = invalid   [optional]
  extrinsics.npy             (N, 4, 4) world-to-camera                         [optional]
  intrinsics.npy             (N, 3, 3)                                         [optional]
  prior.npz                  points, conf, extrinsics, intrinsics               [optional]
```
Ground-truth intrinsics refer to the stored images; on reading, everything is brought to the
working width (518) with intrinsics adjusted and the original size kept in ``Views``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from ggpt.geometry.camera import scale_intrinsics
from ggpt.io.images import WORKING_WIDTH, list_images, read_views, write_image
from ggpt.io.prior import read_prior, write_prior
from ggpt.types import Cameras, GroundTruth, Prior, Scene, ValidationError


def read_scene(root: str | Path, target_width: int | None = WORKING_WIDTH, prior_name: str = "prior.npz",
               with_prior: bool = True) -> Scene:
    """Read a scene folder; ground truth and prior are loaded when present."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"scene folder {root} does not exist")
    paths = list_images(root / "images")
    views = read_views(paths, target_width)
    n, h, w = len(views), views.height, views.width
    gt = _read_ground_truth(root, paths, views) if (root / "extrinsics.npy").exists() else None
    prior = None
    prior_path = root / prior_name
    if with_prior and prior_path.exists():
        prior = read_prior(prior_path)
        if len(prior) != n:
            raise ValidationError(f"prior {prior_path}: {len(prior)} point maps but {n} images in {root / 'images'}")
        if (prior.cameras.width, prior.cameras.height) != (w, h):
            raise ValidationError(f"prior {prior_path}: point maps are {prior.cameras.width}x{prior.cameras.height}; "
                                  f"expected the working size {w}x{h} of the images")
    return Scene(views, gt, prior, str(root))


def _load_array(path: Path, expected: str) -> np.ndarray:
    if not path.exists():
        raise FileNotFoundError(f"{path} does not exist; expected {expected}")
    try:
        a = np.load(path, allow_pickle=False)
    except (ValueError, OSError) as exc:
        raise ValidationError(f"{path}: not a readable .npy file ({exc}); expected {expected}") from exc
    if not np.issubdtype(a.dtype, np.floating):
        raise ValidationError(f"{path}: dtype {a.dtype}; expected floating point ({expected})")
    return a


def _read_ground_truth(root: Path, paths: list[Path], views) -> GroundTruth:
    n, h, w = len(views), views.height, views.width
    depth_dir = root / "depths"
    if depth_dir.is_dir():
        stems = {p.stem for p in paths}
        orphans = sorted(f.name for f in depth_dir.glob("*.npy") if f.stem not in stems)
        if orphans:
            raise ValidationError(f"{depth_dir}: depth {orphans[0]} has no image in {root / 'images'} "
                                  f"(expected one image per depth map, same stem; {len(orphans)} unmatched)")
    ext = _load_array(root / "extrinsics.npy", "(N, 4, 4) world-to-camera matrices")
    if ext.ndim == 3 and ext.shape[1:] == (3, 4):
        ext = np.concatenate([ext, np.tile([[[0, 0, 0, 1.0]]], (ext.shape[0], 1, 1))], axis=1)
    if ext.ndim != 3 or ext.shape[1:] != (4, 4):
        raise ValidationError(f"{root / 'extrinsics.npy'}: shape {ext.shape}; expected (N, 4, 4) world-to-camera")
    if ext.shape[0] != n:
        raise ValidationError(f"{root / 'extrinsics.npy'}: {ext.shape[0]} extrinsics but {n} images in {root / 'images'}")
    K = _load_array(root / "intrinsics.npy", "(N, 3, 3) pinhole intrinsics")
    if K.shape == (3, 3):
        K = np.broadcast_to(K, (n, 3, 3))
    if K.ndim != 3 or K.shape[1:] != (3, 3):
        raise ValidationError(f"{root / 'intrinsics.npy'}: shape {K.shape}; expected (N, 3, 3)")
    if K.shape[0] != n:
        raise ValidationError(f"{root / 'intrinsics.npy'}: {K.shape[0]} intrinsics but {n} images in {root / 'images'}")
    sizes = views.original_sizes
    K_t = torch.from_numpy(np.ascontiguousarray(K, dtype=np.float32))
    sx = torch.tensor([w / s[0] for s in sizes])
    sy = torch.tensor([h / s[1] for s in sizes])
    K_work = torch.stack([scale_intrinsics(K_t[i], float(sx[i]), float(sy[i])) for i in range(n)])
    cams = Cameras(torch.from_numpy(ext.astype(np.float32)), K_work, w, h, source=str(root))
    depths = torch.zeros(n, h, w)
    if depth_dir.is_dir():
        for i, p in enumerate(paths):
            f = depth_dir / f"{p.stem}.npy"
            d = _load_array(f, "(H, W) depth in metres")
            if d.ndim != 2:
                raise ValidationError(f"{f}: shape {d.shape}; expected (H, W) depth in metres")
            depths[i] = torch.from_numpy(_resize_depth(d.astype(np.float32), w, h))
    return GroundTruth(depths, cams)


def _resize_depth(d: np.ndarray, w: int, h: int) -> np.ndarray:
    """Nearest-neighbour resize (never mixes depths across a discontinuity)."""
    if d.shape == (h, w):
        return d
    return d[_nearest(d.shape[0], h)][:, _nearest(d.shape[1], w)]


def _nearest(src: int, dst: int) -> np.ndarray:
    """Indices of the source pixels nearest to the centres of ``dst`` resampled pixels."""
    return np.clip(((np.arange(dst) + 0.5) * src / dst).astype(int), 0, src - 1)


def write_scene(scene: Scene, root: str | Path, image_format: str = "png", depth_dtype=np.float32,
                prior_name: str = "prior.npz") -> Path:
    """Write a scene folder at the views' working resolution (readable by ``read_scene``)."""
    root = Path(root)
    (root / "images").mkdir(parents=True, exist_ok=True)
    names = [f"{i:06d}" for i in range(len(scene.views))]
    for name, img in zip(names, scene.views.images):
        write_image(root / "images" / f"{name}.{image_format}", img)
    if scene.gt is not None:
        (root / "depths").mkdir(exist_ok=True)
        for name, d in zip(names, scene.gt.depths):
            np.save(root / "depths" / f"{name}.npy", d.numpy().astype(depth_dtype))
        np.save(root / "extrinsics.npy", scene.gt.cameras.extrinsics.numpy().astype(np.float32))
        np.save(root / "intrinsics.npy", scene.gt.cameras.intrinsics.numpy().astype(np.float32))
    if scene.prior is not None:
        write_prior(scene.prior, root / prior_name)
    return root


def read_prior_for(scene: Scene, path: str | Path) -> Prior:
    """Read another prior file for a scene and check it matches the scene's views."""
    prior = read_prior(path)
    if len(prior) != len(scene.views) or (prior.cameras.width, prior.cameras.height) != (scene.views.width,
                                                                                          scene.views.height):
        raise ValidationError(f"prior {path}: {len(prior)} maps of {prior.cameras.width}x{prior.cameras.height}; "
                              f"expected {len(scene.views)} of {scene.views.width}x{scene.views.height}")
    return prior


def list_scene_dirs(root: str | Path, limit: int | None = None) -> list[Path]:
    """``root`` itself when it is a scene folder (has ``images/``), else its scene sub-folders, sorted."""
    root = Path(root)
    if (root / "images").is_dir():
        return [root]
    scenes = sorted(p for p in root.iterdir() if (p / "images").is_dir()) if root.is_dir() else []
    if not scenes:
        raise FileNotFoundError(f"{root}: no scene folders (a folder with images/) found")
    return scenes[:limit] if limit else scenes


def resize_scene(scene: Scene, width: int) -> Scene:
    """The scene at another working width: images by area/cubic resampling, depth and prior
    point maps by nearest neighbour (never mixing across discontinuities), intrinsics scaled."""
    import cv2

    from ggpt.io.images import working_size
    from ggpt.types import Views

    v = scene.views
    w, h = working_size(v.width, v.height, width)
    interp = cv2.INTER_AREA if w < v.width else cv2.INTER_CUBIC
    imgs = np.stack([cv2.resize(im, (w, h), interpolation=interp) for im in v.images.numpy()]).clip(0, 1)
    views = Views(torch.from_numpy(imgs), list(v.names), list(v.original_sizes))
    ys, xs = _nearest(v.height, h), _nearest(v.width, w)
    gt = prior = None
    if scene.gt is not None:
        gt = GroundTruth(scene.gt.depths[:, ys][:, :, xs], scene.gt.cameras.scaled(w, h))
    if scene.prior is not None:
        p = scene.prior
        prior = Prior(p.points[:, ys][:, :, xs], p.conf[:, ys][:, :, xs], p.cameras.scaled(w, h))
    return Scene(views, gt, prior, scene.root)
