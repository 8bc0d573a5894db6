"""Prior backend ``pi3``: Pi3 (Wang et al., 2025) through its package ``pi3``.

Checked against yyfz/Pi3 (``example.py`` and ``pi3/models/pi3.py`` at commit 11e5fa3d,
``pi3/utils/basic.py`` at commit 55831105; package name ``pi3`` 0.1):

- ``from pi3.models.pi3 import Pi3``; ``Pi3.from_pretrained("yyfz233/Pi3")``.
- Input: (B, N, 3, H, W) RGB in [0, 1] (ImageNet normalisation happens inside ``forward``); H and W
  multiples of 14. ``load_images_as_tensor`` resizes (no crop) to the largest multiple-of-14 size
  with at most 255,000 pixels at the original aspect, which this adapter reproduces.
- Output dict: ``points`` (B, N, H, W, 3) world points, ``local_points`` (B, N, H, W, 3) in each
  camera's frame (OpenCV axes), ``conf`` (B, N, H, W, 1) logits (the example keeps
  ``sigmoid(conf) > 0.1``), ``camera_poses`` (B, N, 4, 4) **camera-to-world** (the model itself
  computes ``points = camera_poses @ local_points``).
- No intrinsics: they are fitted per view to ``local_points`` on the pixel grid (pixel centre
  (0, 0) top-left) by least squares; the depth is ``local_points`` z.

Pi3 takes no calibration input: known ``intrinsics`` replace the fitted ones (the depth is kept).
"""

from __future__ import annotations

import logging

import torch

from ggpt.prior._convert import (as_intrinsics, autocast, cam_to_world_to_extrinsics, fit_intrinsics, load_pretrained,
                                 model_images, pixel_limited_size, prior_from_depth, require, resize_intrinsics)
from ggpt.types import Prior, Scene

log = logging.getLogger(__name__)

WEIGHTS = "yyfz233/Pi3"
INSTALL = "pip install 'ggpt[pi3]'  (Pi3's package: pip install git+https://github.com/yyfz/Pi3)"
PATCH = 14
PIXEL_LIMIT = 255_000


def predict(scene: Scene, *, device: str = "cpu", intrinsics=None, checkpoint: str = WEIGHTS,
            dtype: torch.dtype | None = None) -> Prior:
    """Pi3's depth, confidence and cameras as a ggpt prior at the working resolution.

    Args:
        scene: views at working resolution (N, H, W, 3).
        device: torch device for the model.
        intrinsics: known K at working resolution ((3, 3) or (N, 3, 3)): used instead of the fitted K.
        checkpoint: a Hugging Face model id or a local folder for ``Pi3.from_pretrained``.
        dtype: autocast dtype on CUDA (default bfloat16 where supported, else float16); none on CPU.
    Returns:
        the prior; ``conf`` is sigmoid of Pi3's confidence logits (in (0, 1)).
    """
    models = require("pi3", "pi3.models.pi3", INSTALL)
    n = len(scene.views)
    K_known = as_intrinsics(intrinsics, n, "pi3")
    model = load_pretrained("pi3", models.Pi3, checkpoint, device)
    size = pixel_limited_size(scene.views.width, scene.views.height, PIXEL_LIMIT, PATCH)
    images = model_images(scene.views.images, size).to(device)
    with torch.no_grad(), autocast(device, dtype):
        out = model(images[None])
    local = out["local_points"][0].float().cpu()
    conf = torch.sigmoid(out["conf"][0, ..., 0].float().cpu())
    if K_known is not None:
        K = resize_intrinsics(K_known, (scene.views.width, scene.views.height), size)
    else:
        K = fit_intrinsics(local, conf)
    E = cam_to_world_to_extrinsics(out["camera_poses"][0].float().cpu())
    return prior_from_depth(local[..., 2], conf, E, K, scene, source=f"pi3 ({checkpoint})")

