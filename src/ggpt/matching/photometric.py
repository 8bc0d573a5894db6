"""Image warping and patch statistics used by the weights-free matcher (numpy / OpenCV)."""

from __future__ import annotations

import cv2
import numpy as np


def to_gray_u8(image: np.ndarray) -> np.ndarray:
    """(H, W, 3) float RGB in [0, 1] -> (H, W) uint8 luminance."""
    gray = image @ np.array([0.299, 0.587, 0.114], dtype=np.float32)
    return np.clip(gray * 255.0 + 0.5, 0, 255).astype(np.uint8)


def remap(image: np.ndarray, warp: np.ndarray, border: int = cv2.BORDER_REPLICATE) -> np.ndarray:
    """Bilinear lookup ``image[warp]``.

    Args:
        image: (H', W') or (H', W', C) array.
        warp: (H, W, 2) float32 positions (x, y) in the pixels of ``image``.
    Returns:
        (H, W) or (H, W, C) array of image's dtype.
    """
    warp = np.ascontiguousarray(warp, dtype=np.float32)
    return cv2.remap(image, warp[..., 0], warp[..., 1], interpolation=cv2.INTER_LINEAR, borderMode=border)


def local_ncc(a: np.ndarray, b: np.ndarray, radius: int) -> tuple[np.ndarray, np.ndarray]:
    """Normalised cross-correlation of the (2r+1)^2 windows around every pixel of two aligned images.

    Args:
        a, b: (H, W) float32 images.
        radius: window half-size r.
    Returns:
        ncc (H, W) in [-1, 1], and the standard deviation (H, W) of ``a`` in each window.
    """
    k = (2 * radius + 1, 2 * radius + 1)

    def box(x: np.ndarray) -> np.ndarray:
        return cv2.boxFilter(x, cv2.CV_32F, k, borderType=cv2.BORDER_REFLECT)

    ma, mb = box(a), box(b)
    va = np.maximum(box(a * a) - ma * ma, 0.0)
    vb = np.maximum(box(b * b) - mb * mb, 0.0)
    cov = box(a * b) - ma * mb
    ncc = cov / np.sqrt(va * vb + 1e-10)
    return np.clip(ncc, -1.0, 1.0), np.sqrt(va)

