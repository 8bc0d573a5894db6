"""Prior backend ``vggt``: VGGT (Wang et al., CVPR 2025) through its package ``vggt``.

Checked against facebookresearch/vggt, main branch (README quick start, ``vggt/models/vggt.py``,
``vggt/utils/pose_enc.py`` at commit 62c6f8dc, ``vggt/utils/load_fn.py`` at commit 08014932):

- ``from vggt.models.vggt import VGGT``; ``VGGT.from_pretrained("facebook/VGGT-1B")``.
- Input: (S, 3, H, W) or (B, S, 3, H, W) RGB in [0, 1] (the model normalises internally); H and W
  multiples of 14; ``load_and_preprocess_images`` makes W = 518 and H = round(H0 * 518 / W0 / 14) * 14
  by a plain resize, which is what this adapter does with the working-resolution views.
- Output dict: ``pose_enc`` (B, S, 9), ``depth`` (B, S, H, W, 1), ``depth_conf`` (B, S, H, W),
  ``world_points`` (B, S, H, W, 3), ``world_points_conf``, ``images``.
- ``vggt.utils.pose_enc.pose_encoding_to_extri_intri(pose_enc, (H, W))`` gives extrinsics
  (B, S, 3, 4) **camera-from-world** (OpenCV axes, first camera at the origin) and intrinsics
  (B, S, 3, 3) with the principal point at (W / 2, H / 2), for the pixel grid ``arange(W)``
  (top-left pixel centre at 0, as ggpt). The README recommends points unprojected from the
  depth branch over the point branch; so does this adapter.

VGGT takes no calibration input: known ``intrinsics`` are ignored (logged).
"""

from __future__ import annotations

import logging

import torch

from ggpt.prior._convert import autocast, load_pretrained, model_images, patch_size, prior_from_depth, require
from ggpt.types import Prior, Scene

log = logging.getLogger(__name__)

WEIGHTS = "facebook/VGGT-1B"
INSTALL = "pip install 'ggpt[vggt]'  (VGGT's package: pip install git+https://github.com/facebookresearch/vggt)"
PATCH = 14
MODEL_WIDTH = 518


def predict(scene: Scene, *, device: str = "cpu", intrinsics=None, checkpoint: str = WEIGHTS,
            dtype: torch.dtype | None = None) -> Prior:
    """VGGT's depth, confidence and cameras as a ggpt prior at the working resolution.

    Args:
        scene: views at working resolution (N, H, W, 3).
        device: torch device for the model.
        intrinsics: ignored (VGGT has no calibration input).
        checkpoint: a Hugging Face model id or a local folder for ``VGGT.from_pretrained``.
        dtype: autocast dtype on CUDA (default bfloat16 where supported, else float16); none on CPU.
    Returns:
        the prior; ``conf`` is VGGT's depth confidence (1 + exp, so > 1).
    """
    require("vggt", "vggt", INSTALL)
    models = require("vggt", "vggt.models.vggt", INSTALL)
    pose_enc = require("vggt", "vggt.utils.pose_enc", INSTALL)
    if intrinsics is not None:
        log.info("prior vggt: VGGT takes no calibration input; the given intrinsics are not used")
    model = load_pretrained("vggt", models.VGGT, checkpoint, device)
    size = patch_size(scene.views.width, scene.views.height, MODEL_WIDTH, PATCH)
    images = model_images(scene.views.images, size).to(device)
    with torch.no_grad(), autocast(device, dtype):
        out = model(images[None])
    h, w = images.shape[-2:]
    extrinsics, K = pose_enc.pose_encoding_to_extri_intri(out["pose_enc"], (h, w))
    return prior_from_depth(out["depth"][0, ..., 0].float(), out["depth_conf"][0].float(),
                            extrinsics[0].float(), K[0].float(), scene, source=f"vggt ({checkpoint})")

