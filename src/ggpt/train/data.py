"""Training data: pre-processed windows (aligned once, cached beside each window) and chunk sampling.

A data folder (``ggpt synth train --xs``) holds window folders ``NNNNNN/`` with a scene, the priors
of every profile and ``xs_<profile>.pt`` (real-SfM X_s, ``ggpt.train.windows``). Each
(window, profile) with an X_s becomes one ``PreparedScene`` (``refine.ggpt_refiner``): the prior
aligned to X_s, the classical baseline's output, the ground truth in X_s's frame, the links, on the
grid of every third pixel, and at most ``MAX_GUIDE`` X_s points; it is written once to
``prep_<profile>.pt`` beside the window and read back on later runs.

Sampling matches inference (``ggpt bench refine``: dense stride 6, at most 30k X_s points): the
sampler takes one random phase of the stride-6 grid and the inference share of X_s, and crops a
chunk around a random X_s anchor.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import torch

from ggpt.refine.ggpt_refiner import (
    PreparedScene,
    TrainingBatch,
    collate,
    prepare_training_scene,
    sample_training_chunk,
)
from ggpt.refine.patches import PatchConfig
from ggpt.types import ValidationError

log = logging.getLogger(__name__)

PREP_VERSION = 1
GRID_STRIDE = 3
MAX_GUIDE = 120_000
MODES = ("prior", "baseline")


@dataclass
class SamplingConfig:
    """How chunks are drawn; defaults match ``ggpt bench refine``'s inference settings."""

    dense_stride: int = 6  # every s-th pixel in x and y, as ``GGPTRefineConfig.dense_stride`` at inference
    max_guidance: int | None = 30_000  # X_s share kept, as ``GGPTRefineConfig.max_guidance``
    patches: PatchConfig = None  # type: ignore[assignment]

    def __post_init__(self) -> None:
        if self.patches is None:
            self.patches = PatchConfig()
        if self.dense_stride % GRID_STRIDE:
            raise ValueError(f"SamplingConfig.dense_stride must be a multiple of {GRID_STRIDE}, "
                             f"got {self.dense_stride}")


def window_items(data: str | Path) -> list[tuple[Path, str]]:
    """(window folder, profile) for every cached X_s under ``data`` (sorted)."""
    data = Path(data)
    if not data.is_dir():
        raise FileNotFoundError(f"ggpt train: data folder {data} does not exist")
    items = sorted((p.parent, p.stem[len("xs_"):]) for p in data.glob("*/xs_*.pt"))
    if not items:
        raise FileNotFoundError(f"ggpt train: no windows with a cached X_s (NNNNNN/xs_<profile>.pt) under {data}; "
                                f"make them with `ggpt synth train --xs`")
    return items


def prepare_window(root: str | Path, profile: str, xs_path: str | Path | None = None,
                   cache: str | Path | None = None) -> PreparedScene | None:
    """The ``PreparedScene`` of a window for one profile, read from its cache or made (and cached).

    Args:
        root: the scene folder (images, depths, cameras, ``prior*.npz``).
        profile: the prior profile (``prior.npz`` for vggt, else ``prior_<profile>.npz``).
        xs_path: its cached X_s (default ``root / xs_<profile>.pt``).
        cache: where the prepared file goes (default ``root / prep_<profile>.pt``).
    Returns:
        None when the scene cannot tie its ground truth to X_s (fewer than 3 valid linked pixels).
    """
    from ggpt.io.scene import read_scene
    from ggpt.synth.generate import prior_filename
    from ggpt.train.windows import load_sfm, xs_filename

    root = Path(root)
    xs_path = Path(xs_path) if xs_path is not None else root / xs_filename(profile)
    cache = Path(cache) if cache is not None else root / f"prep_{profile}.pt"
    if cache.is_file():
        d = torch.load(cache, weights_only=False)
        if d.get("version") == PREP_VERSION and d.get("xs_mtime") == xs_path.stat().st_mtime:
            return None if d["scene"] is None else PreparedScene(**d["scene"])
    scene = read_scene(root, prior_name=prior_filename(profile))
    if scene.gt is None or scene.prior is None:
        raise ValidationError(f"ggpt train: {root} needs ground truth and {prior_filename(profile)}")
    sfm = load_sfm(xs_path)
    if sfm.guidance_mask.shape != scene.prior.points.shape[:3]:
        raise ValidationError(f"ggpt train: {xs_path} guidance {tuple(sfm.guidance_mask.shape)} does not match the "
                              f"prior {tuple(scene.prior.points.shape[:3])} of {root}")
    prep = prepare_training_scene(scene.prior, sfm, scene.gt.points(), scene.gt.valid, MODES, GRID_STRIDE, MAX_GUIDE,
                                  name=f"{root.name}/{profile}")
    tmp = cache.with_suffix(".tmp")
    torch.save({"version": PREP_VERSION, "xs_mtime": xs_path.stat().st_mtime,
                "scene": None if prep is None else prep.to_dict()}, tmp)
    tmp.replace(cache)
    return prep


class WindowSet:
    """The prepared training windows of a data folder, and a chunk sampler over them.

    Args:
        data: the data folder; windows are (re)scanned by ``refresh`` so a run picks up windows that
            a background ``ggpt synth train --xs`` finished since.
        sampling: the density of the chunks.
    """

    def __init__(self, data: str | Path, sampling: SamplingConfig | None = None) -> None:
        self.data = Path(data)
        self.sampling = sampling or SamplingConfig()
        self.scenes: list[PreparedScene] = []
        self.names: list[str] = []
        self.refresh()

    def refresh(self) -> int:
        """Prepare windows that appeared since the last call; returns how many are loaded."""
        for root, profile in window_items(self.data):
            name = f"{root.name}/{profile}"
            if name in self.names:
                continue
            prep = prepare_window(root, profile)
            if prep is None:
                log.warning("ggpt train: %s has too few valid linked pixels; skipped", name)
                continue
            self.scenes.append(prep)
            self.names.append(name)
        if not self.scenes:
            raise ValidationError(f"ggpt train: no usable windows under {self.data}")
        return len(self.scenes)

    def sample(self, num_chunks: int, modes: tuple[str, ...], generator: torch.Generator,
               windows: int | None = None, max_tries: int = 20) -> TrainingBatch:
        """``num_chunks`` chunks, each from a random window (of the first ``windows``) and input mode.

        The draw depends only on ``generator`` and the window list, so a step can be reproduced.
        """
        pool = len(self.scenes) if windows is None else min(windows, len(self.scenes))
        out = []
        for _ in range(num_chunks):
            for _ in range(max_tries):
                scene = self.scenes[int(torch.randint(pool, (1,), generator=generator))]
                mode = modes[int(torch.randint(len(modes), (1,), generator=generator))]
                b = sample_training_chunk(scene, mode, generator, self.sampling.patches, self.sampling.dense_stride,
                                          self.sampling.max_guidance)
                if b is not None and bool(b.valid.any()):
                    out.append(b)
                    break
            else:
                raise ValidationError(f"ggpt train: no chunk with supervised points after {max_tries} tries")
        return collate(out)
