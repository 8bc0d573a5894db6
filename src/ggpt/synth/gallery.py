"""A page of pictures: per family, some views, their exact depth and the simulated prior's error map."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from ggpt.types import GroundTruth, Prior, Views


def error_map(prior: Prior, gt: GroundTruth) -> torch.Tensor:
    """(N, H, W) metric error of the prior after robust Sim3 alignment (NaN where gt is invalid)."""
    from ggpt.eval.metrics import align_to_gt

    al = align_to_gt(prior.points, gt)
    err = (al.points - gt.points()).norm(dim=-1)
    return torch.where(gt.valid, err, torch.full_like(err, float("nan")))


def gallery(rows: list[tuple[str, Views, GroundTruth, Prior]], out: str | Path, views_per_row: int = 4,
            max_error_cm: float = 20.0) -> Path:
    """Save a figure: for each (title, views, gt, prior) three strips: RGB, depth, prior error (cm)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    k = views_per_row
    fig, axes = plt.subplots(3 * len(rows), k, figsize=(3.2 * k, 2.5 * 3 * len(rows)), squeeze=False)
    for r, (title, views, gt, prior) in enumerate(rows):
        idx = np.linspace(0, len(views) - 1, min(k, len(views))).round().astype(int)
        err = error_map(prior, gt) * 100
        depth = gt.depths
        dmax = float(depth[gt.valid].quantile(0.98)) if gt.valid.any() else 1.0
        for c in range(k):
            for j in range(3):
                axes[3 * r + j, c].axis("off")
            if c >= len(idx):
                continue
            i = int(idx[c])
            axes[3 * r, c].imshow(views.images[i].numpy())
            d = np.ma.masked_where(~gt.valid[i].numpy(), depth[i].numpy())
            axes[3 * r + 1, c].imshow(d, cmap="turbo", vmin=0, vmax=dmax)
            e = np.ma.masked_invalid(err[i].numpy())
            im = axes[3 * r + 2, c].imshow(e, cmap="magma", vmin=0, vmax=max_error_cm)
            if c == 0:
                axes[3 * r, c].set_title(f"{title}: views", loc="left", fontsize=10)
                axes[3 * r + 1, c].set_title(f"depth (0 to {dmax:.1f} m)", loc="left", fontsize=9)
                axes[3 * r + 2, c].set_title(f"prior error after Sim3 (0 to {max_error_cm:.0f} cm)", loc="left",
                                             fontsize=9)
        del im
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out
