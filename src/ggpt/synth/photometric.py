"""What makes real photos hard, applied to a rendered view: exposure and white-balance changes between
views, vignetting, sensor noise, motion blur and JPEG compression.

``degrade(image, rng, cfg)`` works on one display-RGB view after the renderer's camera response; it goes
back to linear light for the physical effects (blur, gains, noise) and returns an 8-bit-exact image.
Every per-view draw comes from ``rng``, always the same draws in the same order, so a sequence is
deterministic given its generator.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

GAMMA = 2.2


@dataclass
class Photometric:
    """Per-view photometric degradations (the defaults are the ``realistic`` benchmark family's).

    Attributes:
        exposure_stops: exposure gain 2^u with u uniform in [-s, s] per view.
        white_balance: std of the log per-channel gains (a few percent).
        vignetting: range of the brightness loss at the image corner, drawn per view.
        shot_noise: signal-dependent noise, std at linear value 1 (variance shot² x).
        read_noise: signal-independent noise std (linear).
        blur_prob: fraction of views with motion blur.
        blur_px: range of the motion-blur length in pixels at width 518 (random direction).
        jpeg_quality: range of the JPEG quality, drawn per view.
    """

    exposure_stops: float = 0.5
    white_balance: float = 0.03
    vignetting: tuple[float, float] = (0.1, 0.4)
    shot_noise: float = 0.02
    read_noise: float = 0.004
    blur_prob: float = 0.35
    blur_px: tuple[float, float] = (2.0, 5.0)
    jpeg_quality: tuple[int, int] = (70, 92)


@dataclass
class ViewEffects:
    """The draws of one view (see ``Photometric``): gains (3,) linear, vignetting, blur vector in pixels, quality."""

    gains: np.ndarray
    vignetting: float
    blur: np.ndarray
    jpeg_quality: int


def draw_effects(rng: np.random.Generator, cfg: Photometric, width: int) -> ViewEffects:
    """One view's effects; always six draws from ``rng`` (plus the noise field in ``degrade``)."""
    exposure = 2.0 ** rng.uniform(-cfg.exposure_stops, cfg.exposure_stops)
    wb = np.exp(rng.normal(0, cfg.white_balance, 3))
    vig = rng.uniform(*cfg.vignetting)
    blurred, length, angle = rng.random() < cfg.blur_prob, rng.uniform(*cfg.blur_px), rng.uniform(0, np.pi)
    quality = int(rng.integers(cfg.jpeg_quality[0], cfg.jpeg_quality[1] + 1))
    length *= width / 518 if blurred else 0.0
    blur = length * np.array([np.cos(angle), np.sin(angle)])
    return ViewEffects((exposure * wb).astype(np.float32), float(vig), blur, quality)


def motion_kernel(blur: np.ndarray) -> np.ndarray:
    """(k, k) float32 line kernel of a motion of ``blur`` = (dx, dy) pixels, summing to 1 (1 x 1 if none)."""
    length = float(np.hypot(*blur))
    if length < 0.5:
        return np.ones((1, 1), np.float32)
    half = int(np.ceil(length / 2))
    size = 2 * half + 1
    t = np.linspace(-0.5, 0.5, 8 * size)
    xs, ys = half + t * blur[0], half + t * blur[1]
    k = np.zeros((size, size), np.float32)
    np.add.at(k, (np.round(ys).astype(int), np.round(xs).astype(int)), 1.0)
    return k / k.sum()


def degrade(image: np.ndarray, rng: np.random.Generator, cfg: Photometric | None = None) -> np.ndarray:
    """Apply one view's photometric effects.

    Args:
        image: (H, W, 3) float display RGB in [0, 1].
        rng: the view's random state.
        cfg: the effects (None: ``Photometric()``).
    Returns:
        (H, W, 3) float32 in [0, 1], multiples of 1/255 (a decoded JPEG).
    """
    import cv2

    cfg = cfg or Photometric()
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"degrade: expected an (H, W, 3) image, got {image.shape}")
    h, w, _ = image.shape
    fx = draw_effects(rng, cfg, w)
    lin = np.clip(image, 0, 1).astype(np.float32) ** GAMMA
    lin = cv2.filter2D(lin, -1, motion_kernel(fx.blur), borderType=cv2.BORDER_REFLECT)
    ys, xs = np.mgrid[0:h, 0:w]
    r2 = ((xs - (w - 1) / 2) ** 2 + (ys - (h - 1) / 2) ** 2) / (((w - 1) / 2) ** 2 + ((h - 1) / 2) ** 2)
    lin = lin * fx.gains[None, None] * (1 - fx.vignetting * r2)[..., None].astype(np.float32)
    std = np.sqrt(cfg.shot_noise ** 2 * np.clip(lin, 0, None) + cfg.read_noise ** 2)
    lin = lin + rng.standard_normal(lin.shape).astype(np.float32) * std
    out = np.clip(lin, 0, 1) ** (1 / GAMMA)
    return jpeg(out, fx.jpeg_quality)


def jpeg(image: np.ndarray, quality: int) -> np.ndarray:
    """(H, W, 3) float RGB in [0, 1] through an 8-bit JPEG encode/decode at ``quality`` (OpenCV)."""
    import cv2

    u8 = np.round(np.clip(image, 0, 1) * 255).astype(np.uint8)
    ok, buf = cv2.imencode(".jpg", u8[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise RuntimeError(f"jpeg: OpenCV could not encode a {image.shape} image at quality {quality}")
    return cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1].astype(np.float32) / 255
