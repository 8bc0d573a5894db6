"""What ``ggpt reconstruct`` reads, checked before any stage runs.

INPUT is one of
- a folder of images (JPEG/PNG/TIFF/..., any sizes; EXIF orientation applied; grayscale, RGBA and
  16-bit converted);
- a scene folder in the project's layout (``images/`` and optionally ground truth and ``prior.npz``);
- a video file: ``frames`` frames sampled evenly with OpenCV.

Rules for a user's folder (each broken rule is a ``ValidationError`` naming the file):
- files whose name is not an image's (``.txt``, ``.xmp``, ``.DS_Store``...) are **skipped with a
  warning**: photo folders carry sidecar files, and skipping them loses nothing;
- a file with an image suffix that does not decode (a truncated JPEG, a renamed text file) **fails**:
  it was meant as a view, and silently dropping a view changes the reconstruction; so does a view
  of one flat colour (a black frame);
- at least two views; two files with the same stem (``a.jpg``, ``a.png``) fail (outputs are named
  by stem); two files with identical pixels fail (a zero baseline triangulates nothing);
- mixed sizes are handled: every view is resized to one working size (width 518, the height of the
  most common aspect ratio; a view of another aspect is stretched to it, which a pinhole camera
  with separate fx, fy describes exactly). Views whose aspect ratio differs from the common one by
  more than ``MAX_ASPECT_CHANGE`` (a portrait among landscapes) fail, with a hint to rotate or
  crop them. Mixed sizes switch bundle adjustment to one PINHOLE camera per view.

``--intrinsics FILE``: (3, 3) for all views or (N, 3, 3) / (N, 9) one per image file, for the
original image sizes, pixel centre (0, 0) at the top-left pixel (add -0.5 to COLMAP's cx, cy);
``.npy``, ``.txt`` / ``.csv`` (whitespace or commas) or ``.json``.
``--poses FILE``: (N, 4, 4) or (N, 3, 4) world-to-camera matrices, one per image file, same formats.
"""

from __future__ import annotations

import hashlib
import json
import logging
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from ggpt.geometry.camera import scale_intrinsics
from ggpt.io.images import IMAGE_SUFFIXES, WORKING_WIDTH, read_image, write_image
from ggpt.types import GroundTruth, ValidationError, Views

log = logging.getLogger(__name__)

VIDEO_SUFFIXES = (".mp4", ".mov", ".avi", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg")
MAX_ASPECT_CHANGE = 0.25  # relative aspect-ratio difference a view may be stretched by
FLAT_STD = 1.0 / 255  # pixel standard deviation (of [0, 1] values) below which a view is one flat colour


@dataclass
class Inputs:
    """The views of a run and what came with them.

    Attributes:
        views: N images at the working size.
        files: N source files (the originals; extracted frames for a video).
        kind: "images", "scene" or "video".
        root: the folder (or video) the views came from.
        gt: ground truth at the working size (scene folders only).
        scene_prior: the scene folder's ``prior.npz`` if it has one.
        intrinsics: (N, 3, 3) known K at the working size, or None.
        poses: (N, 4, 4) known world-to-camera poses, or None.
        mixed_sizes: whether the original sizes differ (per-view cameras in BA).
        warnings: what was skipped or changed, for the log and the report.
        fingerprint: a hash of everything above that a stage depends on (the cache key's root).
    """

    views: Views
    files: list[Path]
    kind: str
    root: Path
    gt: GroundTruth | None = None
    scene_prior: Path | None = None
    intrinsics: torch.Tensor | None = None
    poses: torch.Tensor | None = None
    mixed_sizes: bool = False
    warnings: list[str] = field(default_factory=list)
    fingerprint: str = ""

    def subset(self, idx: list[int]) -> "Inputs":
        """The inputs of views ``idx`` only (same fingerprint: later stages' keys follow the prior's)."""
        sizes = [self.views.original_sizes[i] for i in idx]
        return replace(self, views=self.views.subset(idx), files=[self.files[i] for i in idx],
                       gt=None if self.gt is None else self.gt.subset(idx),
                       intrinsics=None if self.intrinsics is None else self.intrinsics[idx],
                       poses=None if self.poses is None else self.poses[idx], mixed_sizes=len(set(sizes)) > 1)


def load_inputs(source: str | Path, *, width: int = WORKING_WIDTH, max_views: int | None = None,
                frames: int = 8, frames_dir: str | Path | None = None, intrinsics: str | Path | None = None,
                poses: str | Path | None = None) -> Inputs:
    """Read and check everything a run needs before any stage starts.

    Args:
        source: a folder of images, a scene folder (with ``images/``) or a video file.
        width: working width.
        max_views: keep at most this many views, evenly spaced in name order (None: all).
        frames: frames sampled from a video.
        frames_dir: where a video's frames are written (required for a video).
        intrinsics, poses: optional files (see the module docstring).
    Raises:
        ValidationError naming the file and the problem; FileNotFoundError for a missing INPUT.
    """
    source = Path(source)
    if not source.exists():
        raise FileNotFoundError(f"input {source} does not exist; expected a folder of images, a scene folder "
                                "or a video file")
    warnings: list[str] = []
    gt, scene_prior = None, None
    if source.is_file():
        if source.suffix.lower() not in VIDEO_SUFFIXES:
            raise ValidationError(f"input {source}: a file that is not a video ({', '.join(VIDEO_SUFFIXES)}); "
                                  "expected a folder of images, a scene folder or a video file")
        if frames_dir is None:
            raise ValueError("load_inputs: a video needs frames_dir, the folder its frames are written to")
        files, kind = extract_frames(source, frames, Path(frames_dir)), "video"
    elif (source / "images").is_dir():
        files, kind = image_files(source / "images", warnings), "scene"
        scene_prior = source / "prior.npz" if (source / "prior.npz").is_file() else None
    else:
        files, kind = image_files(source, warnings), "images"
    n_files = len(files)
    K_orig = read_intrinsics(intrinsics, n_files) if intrinsics is not None else None
    E = read_poses(poses, n_files) if poses is not None else None
    keep = select_views(n_files, max_views)
    if len(keep) < n_files:
        warnings.append(f"using {len(keep)} of {n_files} views, evenly spaced (--max-views {max_views})")
        files = [files[i] for i in keep]
    arrays, sizes, mixed = read_common_size(files, width, warnings)
    check_texture(files, arrays)
    check_distinct(files, arrays)
    views = Views(torch.from_numpy(np.stack(arrays)), [p.stem for p in files], sizes)
    if kind == "scene" and (source / "extrinsics.npy").exists():
        gt = scene_ground_truth(source, views, keep, n_files)
    K = None
    if K_orig is not None:
        K = torch.stack([scale_intrinsics(K_orig[i], views.width / sizes[j][0], views.height / sizes[j][1])
                         for j, i in enumerate(keep)])
    poses_t = E[keep] if E is not None else None
    for w in warnings:
        log.warning("%s", w)
    inputs = Inputs(views, files, kind, source, gt, scene_prior, K, poses_t, mixed, warnings)
    inputs.fingerprint = fingerprint(inputs, width)
    return inputs


def image_files(folder: Path, warnings: list[str]) -> list[Path]:
    """The image files of a folder in name order; other files are skipped with a warning."""
    entries = sorted(p for p in folder.iterdir() if p.is_file() and not p.name.startswith("."))
    files = [p for p in entries if p.suffix.lower() in IMAGE_SUFFIXES]
    others = [p.name for p in entries if p.suffix.lower() not in IMAGE_SUFFIXES]
    if others:
        warnings.append(f"{folder}: skipped {len(others)} file(s) that are not images by name: "
                        + ", ".join(others[:5]) + (" ..." if len(others) > 5 else ""))
    if not files:
        raise ValidationError(f"input folder {folder}: no images found (expected files ending in "
                              f"{', '.join(IMAGE_SUFFIXES)})")
    if len(files) < 2:
        raise ValidationError(f"input folder {folder}: only one image ({files[0].name}); a reconstruction "
                              "needs at least 2 views of the scene")
    stems: dict[str, Path] = {}
    for p in files:
        if p.stem in stems:
            raise ValidationError(f"input folder {folder}: {stems[p.stem].name} and {p.name} share the name "
                                  f"{p.stem!r}; outputs are named by the file stem, rename one of them")
        stems[p.stem] = p
    return files


def select_views(n: int, max_views: int | None) -> list[int]:
    """Indices of at most ``max_views`` of ``n`` views, evenly spaced, first and last included."""
    if max_views is None or n <= max_views:
        return list(range(n))
    if max_views < 2:
        raise ValidationError(f"--max-views {max_views}: a reconstruction needs at least 2 views")
    return sorted({int(round(x)) for x in np.linspace(0, n - 1, max_views)})


def read_common_size(files: list[Path], width: int, warnings: list[str]
                     ) -> tuple[list[np.ndarray], list[tuple[int, int]], bool]:
    """Decode every file and bring it to one working size (see the module docstring).

    Returns:
        N (H, W, 3) float32 arrays, the N original (width, height), and whether the sizes differ.
    """
    import cv2

    arrays, sizes = [], []
    for p in files:
        a, size = read_image(p, width)  # a ValidationError naming the file if it does not decode
        arrays.append(a)
        sizes.append(size)
    aspects = np.array([h / w for w, h in sizes])
    common = float(np.median(aspects))
    heights = [a.shape[0] for a in arrays]
    target_h = max(set(heights), key=lambda h: (heights.count(h), -abs(h / width - common)))
    target_aspect = target_h / width
    stretched = []
    for i, (p, a) in enumerate(zip(files, arrays)):
        change = abs(aspects[i] / target_aspect - 1)
        if change > MAX_ASPECT_CHANGE:
            raise ValidationError(f"image {p}: {sizes[i][0]}x{sizes[i][1]} has aspect ratio {1 / aspects[i]:.2f}, "
                                  f"the other views {1 / target_aspect:.2f} ({change * 100:.0f} % apart, at most "
                                  f"{MAX_ASPECT_CHANGE * 100:.0f} % is accepted); rotate or crop it like the others, "
                                  "or leave it out")
        if a.shape[0] != target_h:
            arrays[i] = np.clip(cv2.resize(a, (width, target_h), interpolation=cv2.INTER_AREA), 0, 1)
            stretched.append(p.name)
    if stretched:
        warnings.append(f"{len(stretched)} view(s) of another aspect ratio stretched to {width}x{target_h}: "
                        + ", ".join(stretched[:5]) + (" ..." if len(stretched) > 5 else ""))
    mixed = len(set(sizes)) > 1
    if mixed:
        warnings.append(f"images of {len(set(sizes))} different sizes: bundle adjustment uses one PINHOLE "
                        "camera per view")
    return arrays, sizes, mixed


def check_texture(files: list[Path], arrays: list[np.ndarray]) -> None:
    """Fail on a view of one flat colour (a black frame, a lens cap): nothing in it can be matched."""
    for p, a in zip(files, arrays):
        if float(a.std()) < FLAT_STD:
            rgb = tuple(int(round(float(c) * 255)) for c in a.reshape(-1, 3).mean(0))
            raise ValidationError(f"image {p}: every pixel is about the same colour (RGB {rgb}); nothing in it can be "
                                  "matched or placed: remove it")


def check_distinct(files: list[Path], arrays: list[np.ndarray]) -> None:
    """Fail when two views have identical pixels (detected by a hash of the working-size image)."""
    seen: dict[str, Path] = {}
    for p, a in zip(files, arrays):
        h = hashlib.sha1(np.ascontiguousarray(a).tobytes()).hexdigest()
        if h in seen:
            raise ValidationError(f"images {seen[h]} and {p} are identical; two copies of one photo add no "
                                  "baseline (nothing can be triangulated between them): remove one")
        seen[h] = p


def extract_frames(video: Path, count: int, out: Path) -> list[Path]:
    """Sample ``count`` frames evenly from a video with OpenCV and write them as PNG into ``out``.

    Returns:
        the frame files, named ``frame_<index in the video>.png``.
    """
    import cv2

    if count < 2:
        raise ValidationError(f"--frames {count}: a reconstruction needs at least 2 frames")
    cap = cv2.VideoCapture(str(video))
    try:
        if not cap.isOpened():
            raise ValidationError(f"video {video}: OpenCV cannot open it; expected a readable video file")
        total = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        frames = []
        if total <= 0:  # some containers do not say; read them all
            while True:
                ok, f = cap.read()
                if not ok:
                    break
                frames.append(f)
            total = len(frames)
        if total < 2:
            raise ValidationError(f"video {video}: {total} frame(s) readable; expected at least 2")
        wanted = sorted({int(round(x)) for x in np.linspace(0, total - 1, min(count, total))})
        picked: list[tuple[int, np.ndarray]] = []
        for idx in wanted:
            if frames:
                f = frames[idx]
            else:
                cap.set(cv2.CAP_PROP_POS_FRAMES, idx)
                ok, f = cap.read()
                if not ok:
                    raise ValidationError(f"video {video}: frame {idx} of {total} cannot be decoded")
            picked.append((idx, f))
    finally:
        cap.release()
    out.mkdir(parents=True, exist_ok=True)
    files = []
    for idx, f in picked:
        path = out / f"frame_{idx:06d}.png"
        write_image(path, f[..., ::-1].astype(np.float32) / 255.0)
        files.append(path)
    return files


def _read_matrix_file(path: Path, what: str) -> np.ndarray:
    if not path.exists():
        raise FileNotFoundError(f"{what} file {path} does not exist")
    try:
        if path.suffix == ".npy":
            a = np.load(path, allow_pickle=False)
        elif path.suffix == ".json":
            a = np.asarray(json.loads(path.read_text()), dtype=np.float64)
        else:
            text = path.read_text().replace(",", " ")
            a = np.asarray([float(x) for x in text.split()], dtype=np.float64)
    except (ValueError, OSError, UnicodeDecodeError) as exc:
        raise ValidationError(f"{what} file {path}: cannot be read ({exc}); expected .npy, .json or "
                              "whitespace/comma-separated numbers") from exc
    if not np.issubdtype(a.dtype, np.number) or not np.isfinite(a).all():
        raise ValidationError(f"{what} file {path}: expected finite numbers, got dtype {a.dtype}")
    return a.astype(np.float64)


def read_intrinsics(path: str | Path, n: int) -> torch.Tensor:
    """(n, 3, 3) intrinsics at the original image sizes from a file of one K or one per image."""
    path = Path(path)
    a = _read_matrix_file(path, "intrinsics")
    if a.size == 9:
        K = np.broadcast_to(a.reshape(3, 3), (n, 3, 3)).copy()
    elif a.size == 9 * n:
        K = a.reshape(n, 3, 3)
    else:
        raise ValidationError(f"intrinsics file {path}: shape {a.shape} ({a.size} numbers); expected (3, 3) for "
                              f"all views or ({n}, 3, 3) / ({n}, 9), one per image ({n} images)")
    if not np.allclose(K[:, 2], [0, 0, 1], atol=1e-6) or not np.allclose(K[:, 1, 0], 0, atol=1e-9):
        raise ValidationError(f"intrinsics file {path}: expected K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]]; "
                              f"got a last row {K[0, 2].tolist()}")
    if (K[:, 0, 0] <= 0).any() or (K[:, 1, 1] <= 0).any():
        raise ValidationError(f"intrinsics file {path}: focal lengths must be positive")
    return torch.from_numpy(K).float()


def read_poses(path: str | Path, n: int) -> torch.Tensor:
    """(n, 4, 4) world-to-camera poses from a file of (n, 4, 4) or (n, 3, 4) matrices."""
    path = Path(path)
    a = _read_matrix_file(path, "poses")
    if a.size == 16 * n:
        E = a.reshape(n, 4, 4)
    elif a.size == 12 * n:
        E = np.concatenate([a.reshape(n, 3, 4), np.tile([[[0, 0, 0, 1.0]]], (n, 1, 1))], axis=1)
    else:
        raise ValidationError(f"poses file {path}: shape {a.shape} ({a.size} numbers); expected ({n}, 4, 4) or "
                              f"({n}, 3, 4) world-to-camera matrices, one per image ({n} images)")
    if not np.allclose(E[:, 3], [0, 0, 0, 1], atol=1e-6):
        raise ValidationError(f"poses file {path}: the last row of every 4x4 matrix must be [0, 0, 0, 1]")
    R = E[:, :3, :3]
    orth = np.abs(R @ R.transpose(0, 2, 1) - np.eye(3)).max(axis=(1, 2))
    bad = [i for i in range(n) if orth[i] > 1e-3 or np.linalg.det(R[i]) <= 0]
    if bad:
        raise ValidationError(f"poses file {path}: matrix {bad[0]} (of {len(bad)} bad) has no rotation in its "
                              "top-left 3x3 (expected orthonormal with determinant +1, world-to-camera)")
    return torch.from_numpy(E).float()


def scene_ground_truth(root: Path, views: Views, keep: list[int], n_files: int) -> GroundTruth:
    """The ground truth of a scene folder at the views' working size, for the kept views."""
    from ggpt.io.scene import read_scene

    scene = read_scene(root, target_width=views.width, with_prior=False)
    if scene.gt is None or len(scene.gt.cameras) != n_files:
        raise ValidationError(f"scene {root}: ground truth for {0 if scene.gt is None else len(scene.gt.cameras)} "
                              f"views; expected {n_files}")
    if tuple(scene.gt.depths.shape[1:]) != (views.height, views.width):
        raise ValidationError(f"scene {root}: ground-truth depth at {tuple(scene.gt.depths.shape[1:])}; expected "
                              f"the working size {(views.height, views.width)} (scene images must share one size)")
    return scene.gt.subset(keep)


def fingerprint(inputs: Inputs, width: int) -> str:
    """A hash of the input files' bytes, the working width and the known cameras."""
    h = hashlib.sha1(f"width={width}".encode())
    for p in inputs.files:
        h.update(p.name.encode())
        h.update(hashlib.sha1(p.read_bytes()).digest())
    for t in (inputs.intrinsics, inputs.poses):
        h.update(b"none" if t is None else t.numpy().tobytes())
    return h.hexdigest()
