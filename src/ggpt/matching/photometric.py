"""Image warping and patch statistics used by the weights-free matcher (numpy / OpenCV)."""

from __future__ import annotations

import cv2
import numpy as np


def to_gray(image: np.ndarray) -> np.ndarray:
    """(H, W, 3) float RGB in [0, 1] -> (H, W) float32 luminance in [0, 1]."""
    return (image @ np.array([0.299, 0.587, 0.114], dtype=np.float32)).astype(np.float32)


def quantise_u8(gray: np.ndarray) -> np.ndarray:
    """(H, W) float gray in [0, 1] -> uint8."""
    return np.clip(gray * 255.0 + 0.5, 0, 255).astype(np.uint8)


def enhance(gray: np.ndarray, noise_sigma: float, context_sigma: float, floor: float) -> np.ndarray:
    """Local contrast normalisation for matching faint texture: (H, W) float in [0, 1] -> uint8.

    A Gaussian of ``noise_sigma`` px removes the per-image sensor noise (it does not repeat between
    views, the surface texture does); the result minus its local mean (Gaussian of ``context_sigma``)
    is divided by the local standard deviation, floored at ``floor`` (gray levels of [0, 1]) so that
    truly flat regions are not blown up to noise, and mapped to uint8 around 128 (+-3 std saturate).
    """
    g = cv2.GaussianBlur(gray, (0, 0), noise_sigma) if noise_sigma > 0 else gray
    mean = cv2.GaussianBlur(g, (0, 0), context_sigma)
    d = g - mean
    std = np.sqrt(np.maximum(cv2.GaussianBlur(d * d, (0, 0), context_sigma), 0.0))
    z = d / np.maximum(std, floor)
    return np.clip(128.0 + z * (127.0 / 3.0) + 0.5, 0, 255).astype(np.uint8)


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

