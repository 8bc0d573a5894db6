"""Prior backend ``da3``: Depth Anything 3 (ByteDance Seed, 2025) through its package ``depth_anything_3``.

Checked against ByteDance-Seed/Depth-Anything-3 (``src/depth_anything_3/api.py`` at commit
11a70dd3, ``src/depth_anything_3/utils/io/input_processor.py`` at commit 429be544; PyPI
``depth-anything-3`` 0.1.1):

- ``from depth_anything_3.api import DepthAnything3``;
  ``DepthAnything3.from_pretrained("depth-anything/DA3-LARGE")`` (also DA3-GIANT, DA3NESTED-GIANT-LARGE...).
- ``model.inference(images, intrinsics=None, process_res=504, process_res_method="upper_bound_resize")``
  with a list of (H, W, 3) uint8 RGB arrays: each image is resized (no crop) so that its longest
  side is 504, then each side to the nearest multiple of 14; given intrinsics (N, 3, 3) at the
  input size are rescaled alike. This adapter hands over images already at that size.
- The returned ``Prediction`` has ``depth`` (N, h, w) z-depth, ``conf`` (N, h, w), ``extrinsics``
  (N, 3, 4) **world-to-camera** (OpenCV), ``intrinsics`` (N, 3, 3) at (w, h) and
  ``processed_images`` (N, h, w, 3) uint8.
- Known ``intrinsics`` are passed in as calibration (rescaled to the model's size); the prior uses
  the intrinsics DA3 returns with its depth.
"""

from __future__ import annotations

import numpy as np
import torch

from ggpt.prior._convert import (as_intrinsics, load_pretrained, model_images, patch_size, prior_from_depth,
                                 require, resize_intrinsics)
from ggpt.types import Prior, Scene, ValidationError

WEIGHTS = "depth-anything/DA3-LARGE"
INSTALL = "pip install 'ggpt[da3]'  (Depth Anything 3's package: pip install depth-anything-3)"
PATCH = 14
PROCESS_RES = 504


def predict(scene: Scene, *, device: str = "cpu", intrinsics=None, checkpoint: str = WEIGHTS) -> Prior:
    """Depth Anything 3's depth, confidence and cameras as a ggpt prior at the working resolution.

    Args:
        scene: views at working resolution (N, H, W, 3).
        device: torch device for the model.
        intrinsics: known K at working resolution ((3, 3) or (N, 3, 3)), given to the model.
        checkpoint: a Hugging Face model id or a local folder for ``DepthAnything3.from_pretrained``.
    Returns:
        the prior; ``conf`` is DA3's confidence (clamped to be positive).
    """
    api = require("da3", "depth_anything_3.api", INSTALL)
    n, W, H = len(scene.views), scene.views.width, scene.views.height
    K_known = as_intrinsics(intrinsics, n, "da3")
    model = load_pretrained("da3", api.DepthAnything3, checkpoint, device)
    size = _process_size(W, H)
    images = model_images(scene.views.images, size).permute(0, 2, 3, 1).numpy()
    images = [np.round(im * 255).astype(np.uint8) for im in images]
    K_in = None if K_known is None else resize_intrinsics(K_known, (W, H), size).numpy().astype(np.float32)
    with torch.no_grad():
        pred = model.inference(images, intrinsics=K_in, process_res=PROCESS_RES,
                               process_res_method="upper_bound_resize")
    depth = torch.as_tensor(np.asarray(pred.depth), dtype=torch.float32)
    if tuple(depth.shape) != (n, size[1], size[0]):
        raise ValidationError(f"prior da3: depth of shape {tuple(depth.shape)}; expected ({n}, {size[1]}, {size[0]}) "
                              f"for the images handed over (is depth_anything_3 a version with another resizing?)")
    return prior_from_depth(depth, torch.as_tensor(np.asarray(pred.conf), dtype=torch.float32),
                            torch.as_tensor(np.asarray(pred.extrinsics), dtype=torch.float64),
                            torch.as_tensor(np.asarray(pred.intrinsics), dtype=torch.float64), scene,
                            source=f"da3 ({checkpoint})")


def _process_size(width: int, height: int) -> tuple[int, int]:
    """(w, h) DA3 processes at: longest side 504, both sides multiples of 14 (portrait views too)."""
    if width >= height:
        return patch_size(width, height, PROCESS_RES, PATCH)
    h, w = patch_size(height, width, PROCESS_RES, PATCH)
    return w, h
