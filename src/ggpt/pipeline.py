"""The one place that knows the order of the stages.

prior -> dense matching -> sparse BA + batched DLT (X_s, guidance) -> refinement -> outputs.
Each stage is a function of its inputs; this module only chains them, times them and writes
what the user gets.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ggpt.io.ply import write_ply
from ggpt.matching import MatchConfig, match_views
from ggpt.refine.api import refine
from ggpt.sfm import SfMConfig, run_sfm
from ggpt.types import Prior, Reconstruction, SfMResult, Views

log = logging.getLogger(__name__)


@dataclass
class PipelineConfig:
    """How to run the whole chain; each stage's defaults are the paper's."""

    match: MatchConfig = field(default_factory=MatchConfig)
    sfm: SfMConfig = field(default_factory=SfMConfig)
    refine: str = "baseline"  # "prior", "baseline" or "ggpt"
    checkpoint: str | None = None  # GGPT weights for refine == "ggpt"


@dataclass
class PipelineResult:
    prior: Prior
    sfm: SfMResult
    reconstruction: Reconstruction
    timings: dict[str, float]


def reconstruct(views: Views, prior: Prior, config: PipelineConfig | None = None) -> PipelineResult:
    """Ground a feed-forward prior in geometry and refine it.

    Args:
        views: N images at working resolution.
        prior: the feed-forward prediction at the same resolution.
    Returns:
        the SfM result (cameras after BA, X_s) and the refined reconstruction, with timings.
    """
    config = config or PipelineConfig()
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    log.info("matching %d views (%s)", len(views), config.match.matcher)
    matches = match_views(views, prior, config.match)
    timings["time_matching_s"] = time.perf_counter() - t0
    t1 = time.perf_counter()
    sfm = run_sfm(views, prior, matches, config.sfm)
    del matches
    timings["time_sfm_s"] = time.perf_counter() - t1
    log.info("SfM: %d points, BA %s", len(sfm.points), "converged" if sfm.ba_converged else "kept the prior's cameras")
    t2 = time.perf_counter()
    rec = refine(prior, sfm, method=config.refine, checkpoint=config.checkpoint, colors=views.images)
    timings["time_refine_s"] = time.perf_counter() - t2
    timings["time_total_s"] = time.perf_counter() - t0
    return PipelineResult(prior, sfm, rec, timings)


def write_outputs(result: PipelineResult, views: Views, out: str | Path) -> dict[str, Path]:
    """Write the dense cloud and depth maps, plus the SfM outputs of ``ggpt sfm`` (X_s PLY, COLMAP
    model in ``sparse/``, guidance, summary), into ``out``."""
    from ggpt.geometry.camera import transform_points
    from ggpt.sfm.cli import write_sfm

    out = Path(out)
    rec = result.reconstruction
    write_sfm(out, result.sfm, [f"{n}.png" for n in views.names], views.original_sizes, extra=result.timings)
    paths = {
        "dense": write_ply(out / "dense.ply", rec.points.reshape(-1, 3).numpy(), rec.colors.reshape(-1, 3).numpy(),
                           {"confidence": rec.conf.reshape(-1).numpy()}),
        "sparse": out / "sfm_points.ply",
        "colmap": out / "sparse",
        "guidance": out / "guidance.npz",
    }
    n, h, w, _ = rec.points.shape
    depth = transform_points(rec.cameras.extrinsics, rec.points.reshape(n, -1, 3))[..., 2].reshape(n, h, w)
    np.savez_compressed(out / "depths.npz", depth=depth.numpy(), extrinsics=rec.cameras.extrinsics.numpy(),
                        intrinsics=rec.cameras.intrinsics.numpy(), names=np.array(views.names))
    paths["depths"] = out / "depths.npz"
    return paths
