"""Image reading: any common format and size, resized to the working width."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from PIL import Image, ImageOps, UnidentifiedImageError

from ggpt.types import ValidationError, Views

WORKING_WIDTH = 518
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")


def working_size(width: int, height: int, target_width: int = WORKING_WIDTH) -> tuple[int, int]:
    """(W, H) at the working width, aspect preserved (height rounded to an integer)."""
    return target_width, max(1, int(round(height * target_width / width)))


def read_image(path: str | Path, target_width: int | None = WORKING_WIDTH) -> tuple[np.ndarray, tuple[int, int]]:
    """Read one image as float32 RGB in [0, 1].

    Handles JPEG/PNG/TIFF/..., 8- and 16-bit, grayscale, palette and RGBA (alpha composited on
    black), and EXIF orientation. Resizes to ``target_width`` (None keeps the size).

    Returns:
        (H, W, 3) float32 array and the original (width, height) after EXIF rotation.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"image {path} does not exist")
    try:
        with Image.open(path) as im:
            im.load()
            im = ImageOps.exif_transpose(im)
            arr = _to_rgb_float(im, path)
    except (UnidentifiedImageError, OSError, SyntaxError) as exc:
        raise ValidationError(f"image {path}: cannot be decoded ({exc}); expected a readable JPEG/PNG/TIFF file") from exc
    h, w = arr.shape[:2]
    if target_width is not None and w != target_width:
        import cv2

        tw, th = working_size(w, h, target_width)
        interp = cv2.INTER_AREA if tw < w else cv2.INTER_CUBIC
        arr = np.clip(cv2.resize(arr, (tw, th), interpolation=interp), 0.0, 1.0)
    return arr.astype(np.float32), (w, h)


def _to_rgb_float(im: Image.Image, path: Path) -> np.ndarray:
    if im.mode in ("I;16", "I;16B", "I;16L", "I"):
        a = np.asarray(im).astype(np.float32)
        a = a / (65535.0 if a.max() > 255 else 255.0)
        return np.repeat(a[..., None], 3, axis=-1)
    if im.mode == "F":
        a = np.asarray(im).astype(np.float32)
        return np.repeat(np.clip(a, 0, 1)[..., None], 3, axis=-1)
    if im.mode in ("RGBA", "LA", "P", "PA"):
        im = im.convert("RGBA")
        a = np.asarray(im).astype(np.float32) / 255.0
        return a[..., :3] * a[..., 3:4]
    if im.mode != "RGB":
        im = im.convert("RGB")
    a = np.asarray(im)
    if a.dtype == np.uint16:
        return a.astype(np.float32) / 65535.0
    return a.astype(np.float32) / 255.0


def list_images(folder: str | Path) -> list[Path]:
    """Image files of a folder in sorted name order."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"image folder {folder} does not exist")
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise ValidationError(f"image folder {folder}: no images found (expected {', '.join(IMAGE_SUFFIXES)})")
    return files


def read_views(paths: list[Path], target_width: int | None = WORKING_WIDTH) -> Views:
    """Read images into Views; all must share one working size after resizing."""
    arrays, sizes = [], []
    for p in paths:
        a, size = read_image(p, target_width)
        if arrays and a.shape != arrays[0].shape:
            raise ValidationError(f"image {p}: working size {a.shape[1]}x{a.shape[0]} differs from "
                                  f"{arrays[0].shape[1]}x{arrays[0].shape[0]} of {paths[0]}; all views of a scene "
                                  "must share one aspect ratio")
        arrays.append(a)
        sizes.append(size)
    return Views(torch.from_numpy(np.stack(arrays)), [p.stem for p in paths], sizes)


def write_image(path: str | Path, image: np.ndarray | torch.Tensor) -> None:
    """Write (H, W, 3) float RGB in [0, 1] as an 8-bit image (format from the suffix)."""
    a = image.detach().cpu().numpy() if isinstance(image, torch.Tensor) else np.asarray(image)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray((np.clip(a, 0, 1) * 255 + 0.5).astype(np.uint8)).save(path, quality=95)
