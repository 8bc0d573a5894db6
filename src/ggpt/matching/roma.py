"""Optional RoMa (``romatch``) and RoMa v2 (``romav2``) matchers.

Neither package can be installed or checked on the development machine; the adapters rely only on
the calls their READMEs document, and are tested against fake modules of that shape:

- RoMa (``pip install romatch``): ``romatch.roma_outdoor(device=..., upsample_res=(h, w))``
  returns a model with a ``symmetric`` attribute (set to False here) whose
  ``match(im_A, im_B, device=...)`` takes PIL images and returns ``(warp, certainty)``: warp
  (h, w, 4) holding (x_A, y_A, x_B, y_B) in [-1, 1], and certainty (h, w) in [0, 1].
- RoMa v2 (``pip install romav2``): ``romav2.RoMaV2()`` returns a model whose
  ``match(im_A, im_B)`` returns a dict with ``warp_AB`` (1, h, w, 2), B's coordinates in
  [-1, 1], and ``overlap_AB`` (1, h, w, 1) in [0, 1].

Normalised coordinates use the pixel-area convention, x = (w + 1) / 2 * W - 0.5. Warps are
resampled to the working resolution of the views.
"""

from __future__ import annotations

import numpy as np
import torch
from PIL import Image
from torch import Tensor

from ggpt.matching.base import PairMatch, register_matcher
from ggpt.matching.resample import normalized_to_pixels, resize_field, resize_warp


def _to_pil(image: Tensor) -> Image.Image:
    return Image.fromarray((image.detach().cpu().clamp(0, 1).numpy() * 255 + 0.5).astype(np.uint8))


def _pair_match(warp_b: Tensor, certainty: Tensor, height: int, width: int) -> PairMatch:
    """warp_b (h, w, 2) normalised in B and certainty (h, w) -> PairMatch at (height, width)."""
    pixels = normalized_to_pixels(warp_b.float().cpu(), width, height)
    conf = resize_field(certainty.float().cpu()[..., None], height, width)[..., 0]
    return PairMatch(resize_warp(pixels, height, width).contiguous(), conf.clamp(0, 1).contiguous())


class RoMaMatcher:
    """RoMa (v1, ``romatch``) at ``upsample_res``; the initial warp is ignored."""

    consistency_weighting = False

    def __init__(self, device: str = "cpu", width: int = 1920) -> None:
        try:
            import romatch
        except ImportError as exc:
            raise ImportError("matcher 'roma' needs the romatch package: pip install 'ggpt[roma]'") from exc
        self.device = device
        self.width = width
        self._romatch = romatch
        self._model = None

    def match(self, image_i: Tensor, image_k: Tensor, init: Tensor | None = None) -> PairMatch:
        h, w = image_i.shape[:2]
        if self._model is None:  # built on first use, when the aspect ratio is known
            res = (_multiple(self.width * h / w, 14), _multiple(self.width, 14))
            self._model = self._romatch.roma_outdoor(device=self.device, upsample_res=res)
            self._model.symmetric = False  # one direction per call: warp (h, w, 4)
        with torch.no_grad():
            warp, certainty = self._model.match(_to_pil(image_i), _to_pil(image_k), device=self.device)
        return _pair_match(warp[..., 2:4], certainty, h, w)


class RoMaV2Matcher:
    """RoMa v2 (``romav2``); the initial warp is ignored."""

    consistency_weighting = False

    def __init__(self, device: str = "cpu") -> None:
        try:
            import romav2
        except ImportError as exc:
            raise ImportError("matcher 'romav2' needs the romav2 package: pip install romav2") from exc
        self._model = romav2.RoMaV2().to(device).eval()

    def match(self, image_i: Tensor, image_k: Tensor, init: Tensor | None = None) -> PairMatch:
        h, w = image_i.shape[:2]
        with torch.no_grad():
            preds = self._model.match(_to_pil(image_i), _to_pil(image_k))
        return _pair_match(preds["warp_AB"][0], preds["overlap_AB"][0, ..., 0], h, w)


def _multiple(x: float, m: int) -> int:
    return max(m, int(round(x / m)) * m)


@register_matcher("roma")
def _build_roma(config) -> RoMaMatcher:
    return RoMaMatcher(device=config.device, width=config.roma_width)


@register_matcher("romav2")
def _build_romav2(config) -> RoMaV2Matcher:
    return RoMaV2Matcher(device=config.device)
