"""Optional UFM matcher (package ``uniflowmatch``).

The package cannot be installed or checked on the development machine; the adapter relies only
on the calls its README documents, and is tested against a fake module of that shape:
``uniflowmatch.models.ufm.UniFlowMatchClassificationRefinement.from_pretrained(name)`` (or
``UniFlowMatchConfidence`` for the base model) returns a model whose
``predict_correspondences_batched(source_image=..., target_image=...)`` takes (H, W, 3) uint8
tensors and returns ``result.flow.flow_output`` (B, 2, H, W), the flow in pixels of the source
resolution (target = source pixel + flow), and ``result.covisibility.mask`` (B, H, W) in [0, 1].
The paper uses UFM-Refine (supplementary C.1), the default here.
"""

from __future__ import annotations

import torch
from torch import Tensor

from ggpt.geometry.camera import pixel_grid
from ggpt.matching.base import PairMatch, register_matcher

UFM_REFINE = "infinity1096/UFM-Refine"


class UFMMatcher:
    """UFM at the views' resolution (it resizes internally); the initial warp is ignored."""

    consistency_weighting = False

    def __init__(self, device: str = "cpu", model: str = UFM_REFINE) -> None:
        try:
            from uniflowmatch.models import ufm
        except ImportError as exc:
            raise ImportError("matcher 'ufm' needs the uniflowmatch package: pip install 'ggpt[ufm]' "
                              "(UFM is installed from its repository, github.com/UniFlowMatch/UFM)") from exc
        cls = ufm.UniFlowMatchClassificationRefinement if "Refine" in model else ufm.UniFlowMatchConfidence
        self.device = device
        self._model = cls.from_pretrained(model).to(device).eval()

    def match(self, image_i: Tensor, image_k: Tensor, init: Tensor | None = None) -> PairMatch:
        h, w = image_i.shape[:2]

        def u8(image: Tensor) -> Tensor:
            return (image.detach().clamp(0, 1) * 255 + 0.5).to(torch.uint8).to(self.device)

        with torch.no_grad():
            result = self._model.predict_correspondences_batched(source_image=u8(image_i), target_image=u8(image_k))
        flow = result.flow.flow_output[0].float().cpu().permute(1, 2, 0)
        covisibility = result.covisibility.mask[0].float().cpu().reshape(h, w)
        return PairMatch((pixel_grid(h, w) + flow).contiguous(), covisibility.clamp(0, 1))


@register_matcher("ufm")
def _build_ufm(config) -> UFMMatcher:
    return UFMMatcher(device=config.device, model=config.ufm_model)
