"""One call to refine a prior with an SfM result: ``refine(prior, sfm, method=...)``."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import torch
from torch import Tensor

from ggpt.refine.align import align_prior_to_sfm, transform_maps
from ggpt.refine.baseline import BaselineConfig, refine_baseline
from ggpt.refine.ggpt_refiner import GGPT_METHODS, GGPTRefineConfig, refine_ggpt
from ggpt.types import Prior, Reconstruction, SfMResult

METHODS = ("prior", "baseline", "ggpt", "ggpt_baseline")
GGPT_INPUTS = {m: i for i, m in GGPT_METHODS.items()}  # a GGPT refiner -> the input its network refines


def refine(prior: Prior, sfm: SfMResult, method: str = "baseline", checkpoint: str | Path | torch.nn.Module | None = None,
           config: BaselineConfig | GGPTRefineConfig | None = None, colors: Tensor | None = None) -> Reconstruction:
    """Refine the prior's dense point maps under the guidance of the SfM result.

    Args:
        prior: X_d (N, H, W, 3), confidence and cameras.
        sfm: X_s, the guidance map x_{d->s} and mask, and the refined cameras.
        method: "prior" (the prior aligned to X_s, nothing else), "baseline" (the classical
            refiner, ``refine.baseline``), "ggpt" (the network over patches, on the aligned prior:
            the paper) or "ggpt_baseline" (the network on the baseline's output, a residual).
        checkpoint: for the GGPT methods, a checkpoint folder (``ggpt.model.checkpoint``) or a loaded
            network (``ggpt.weights.shipped_checkpoint_for`` names the shipped one for each input).
        config: ``BaselineConfig`` for "baseline", ``GGPTRefineConfig`` for the GGPT methods (its
            ``input`` is set by the method).
        colors: (N, H, W, 3) RGB for the output, mid-grey if None.
    Returns:
        the refined Reconstruction in X_s's frame.
    """
    if method not in METHODS:
        raise ValueError(f"refine: unknown method {method!r}; expected one of {METHODS}")
    if method == "prior":
        sim = align_prior_to_sfm(prior.points, sfm)
        n, h, w, _ = prior.points.shape
        colors = torch.full((n, h, w, 3), 0.5) if colors is None else colors
        return Reconstruction(transform_maps(sim, prior.points), prior.conf, sfm.cameras, colors, method="prior")
    if method == "baseline":
        if config is not None and not isinstance(config, BaselineConfig):
            raise TypeError(f"refine: method 'baseline' takes a BaselineConfig, got {type(config).__name__}")
        return refine_baseline(prior, sfm, config or BaselineConfig(), colors)
    if config is not None and not isinstance(config, GGPTRefineConfig):
        raise TypeError(f"refine: method {method!r} takes a GGPTRefineConfig, got {type(config).__name__}")
    config = replace(config or GGPTRefineConfig(), input=GGPT_INPUTS[method])
    if checkpoint is None:
        raise ValueError(f"refine: method {method!r} needs a checkpoint (a folder written by "
                         "ggpt.model.checkpoint.save_checkpoint, or a GGPTNet)")
    net = checkpoint if isinstance(checkpoint, torch.nn.Module) else _load(checkpoint, config.device)
    net.eval()
    return refine_ggpt(prior, sfm, net, config, colors)


def _load(path: str | Path, device: str) -> torch.nn.Module:
    from ggpt.model.checkpoint import load_checkpoint

    return load_checkpoint(path, device)
