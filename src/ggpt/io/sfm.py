"""SfM results on disk: ``sfm_points.ply``, a COLMAP model in ``sparse/``, ``guidance.npz`` and ``sfm.json``
(what ``ggpt sfm`` writes)."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import torch

from ggpt.types import SfMResult

log = logging.getLogger(__name__)


def write_sfm(out: Path, res: SfMResult, names: list[str], sizes: list[tuple[int, int]],
              colmap_max_points: int = 200000, extra: dict | None = None) -> None:
    """Write the PLY, COLMAP model, guidance .npz and JSON summary of an SfM result into ``out``.

    ``extra`` goes into ``sfm.json`` and wins over the result's own timings of the same name.
    """
    from ggpt.io.colmap import write_colmap
    from ggpt.io.ply import write_ply

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_ply(out / "sfm_points.ply", res.points.numpy(), res.colors.numpy())
    keep = colmap_subset(len(res.points), colmap_max_points)
    remap = torch.full((len(res.points),), -1, dtype=torch.long)
    remap[keep] = torch.arange(len(keep))
    obs = remap[res.obs_point] >= 0
    write_colmap(out / "sparse", res.cameras, names, sizes, res.points[keep], res.colors[keep],
                 remap[res.obs_point[obs]], res.obs_view[obs], res.obs_pixel[obs])
    np.savez_compressed(out / "guidance.npz", points=res.points.numpy(), colors=res.colors.numpy(),
                        obs_point=res.obs_point.numpy(), obs_view=res.obs_view.numpy(),
                        obs_pixel=res.obs_pixel.numpy(), guidance=res.guidance.numpy(),
                        guidance_mask=res.guidance_mask.numpy(), extrinsics=res.cameras.extrinsics.numpy(),
                        intrinsics=res.cameras.intrinsics.numpy())
    summary = {**res.timings, **(extra or {}), "ba_converged": res.ba_converged, "ba": res.ba_report,
               "excluded_views": res.excluded_views,
               "num_points": len(res.points), "num_observations": len(res.obs_point),
               "colmap_points": len(keep), "guided_fraction": float(res.guidance_mask.float().mean())}
    (out / "sfm.json").write_text(json.dumps(summary, indent=2))


def colmap_subset(m: int, limit: int) -> torch.Tensor:
    """Sorted indices of at most ``limit`` of ``m`` points (all when m <= limit), seeded."""
    if m <= limit:
        return torch.arange(m)
    log.info("COLMAP model: writing %d of %d points", limit, m)
    return torch.randperm(m, generator=torch.Generator().manual_seed(0))[:limit].sort().values
