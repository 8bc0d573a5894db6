"""Prior backend ``mapanything``: MapAnything (Keetha et al., 2025) through its package ``mapanything``.

Checked against facebookresearch/map-anything (README "Image-Only Inference" and "Multi-Modal
Inference" at commit 094e6f06, ``mapanything/utils/image.py`` at commit ece46111):

- ``from mapanything.models import MapAnything``; ``MapAnything.from_pretrained("facebook/map-anything")``
  (``"facebook/map-anything-apache"`` for the Apache-2.0 weights).
- Input: a list of view dicts ``{"img": (H, W, 3) in [0, 255], "intrinsics": (3, 3) optional}``
  passed through ``mapanything.utils.image.preprocess_inputs`` (resize/crop, DINOv2 normalisation;
  a tensor image whose maximum is <= 1 is taken as [0, 1], otherwise cast with ``.byte()``).
  This adapter resizes the views itself to 518 x (multiple of 14) and asks for
  ``resize_mode="fixed_size"`` at exactly that size, so nothing is cropped.
- ``model.infer(views, ...)`` returns one dict per view with ``depth_z`` (1, H, W, 1) z-depth,
  ``conf`` (1, H, W), ``intrinsics`` (1, 3, 3), ``camera_poses`` (1, 4, 4) **camera-to-world**,
  OpenCV axes, and ``pts3d`` (1, H, W, 3) world points (metric).
- Known ``intrinsics`` are passed in as calibration (rescaled to the model's size).
"""

from __future__ import annotations

import torch

from ggpt.prior._convert import (as_intrinsics, cam_to_world_to_extrinsics, load_pretrained, model_images,
                                 patch_size, prior_from_depth, require, resize_intrinsics)
from ggpt.types import Prior, Scene

WEIGHTS = "facebook/map-anything"
INSTALL = ("pip install 'ggpt[mapanything]'  (MapAnything's package: "
           "pip install git+https://github.com/facebookresearch/map-anything)")
PATCH = 14
MODEL_WIDTH = 518


def predict(scene: Scene, *, device: str = "cpu", intrinsics=None, checkpoint: str = WEIGHTS,
            amp_dtype: str = "bf16") -> Prior:
    """MapAnything's depth, confidence and cameras as a ggpt prior at the working resolution.

    Args:
        scene: views at working resolution (N, H, W, 3).
        device: torch device for the model.
        intrinsics: known K at working resolution ((3, 3) or (N, 3, 3)), given to the model.
        checkpoint: a Hugging Face model id or a local folder for ``MapAnything.from_pretrained``.
        amp_dtype: mixed precision on CUDA ("bf16" or "fp16"); none on CPU.
    Returns:
        the prior (metric scale as MapAnything predicts it); ``conf`` is MapAnything's confidence.
    """
    models = require("mapanything", "mapanything.models", INSTALL)
    image_utils = require("mapanything", "mapanything.utils.image", INSTALL)
    n = len(scene.views)
    K_known = as_intrinsics(intrinsics, n, "mapanything")
    model = load_pretrained("mapanything", models.MapAnything, checkpoint, device)
    size = patch_size(scene.views.width, scene.views.height, MODEL_WIDTH, PATCH)
    # (N, h, w, 3) uint8: preprocess_inputs truncates float tensors above 1 with .byte(), so round here
    images = (model_images(scene.views.images, size).permute(0, 2, 3, 1) * 255).round().to(torch.uint8)
    views = []
    for i in range(n):
        view = {"img": images[i]}
        if K_known is not None:
            view["intrinsics"] = resize_intrinsics(K_known[i], (scene.views.width, scene.views.height), size).float()
        views.append(view)
    views = image_utils.preprocess_inputs(views, resize_mode="fixed_size", size=size)
    cuda = str(device).startswith("cuda")
    with torch.no_grad():
        preds = model.infer(views, memory_efficient_inference=False, use_amp=cuda, amp_dtype=amp_dtype,
                            apply_mask=False, mask_edges=False, apply_confidence_mask=False)
    depth = torch.stack([p["depth_z"][0, ..., 0] for p in preds]).float().cpu()
    conf = torch.stack([p["conf"][0] for p in preds]).float().cpu()
    K = torch.stack([p["intrinsics"][0] for p in preds]).double().cpu()
    E = cam_to_world_to_extrinsics(torch.stack([p["camera_poses"][0] for p in preds]).cpu())
    return prior_from_depth(depth, conf, E, K, scene, source=f"mapanything ({checkpoint})")
