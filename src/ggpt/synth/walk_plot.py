"""A top-down picture of a walk-through: free space, obstacles, the route and every camera."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ggpt.synth.walk import Walk
from ggpt.synth.world import World


def plot_walk(world: World, walk: Walk, out: str | Path, title: str = "", marks: tuple[int, ...] = ()) -> Path:
    """Save a PNG seen from above (world x right, y up).

    Grey: walkable cells; dark: obstacles reaching below 2 m (furniture, walls, buildings); dashed: the
    rounded route; dots: camera centres coloured by index with a short line along the optical axis;
    ``marks``: view counts whose last view is labelled (the prefixes of a long sequence).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    fig, ax = plt.subplots(figsize=(9, 9))
    for lo, hi in np.asarray(world.meta["cells"]):
        ax.add_patch(Rectangle(lo[:2], *(hi[:2] - lo[:2]), color="0.9", zorder=0))
    for lo, hi in world.obstacles:
        if lo[2] < 2.0:
            ax.add_patch(Rectangle(lo[:2], *(hi[:2] - lo[:2]), color="0.35", alpha=0.6, lw=0, zorder=1))
    ax.plot(*walk.route.points.T, "k--", lw=0.8, zorder=2)
    c = walk.cameras.centers.numpy()
    axis = walk.cameras.extrinsics[:, 2, :3].numpy()
    span = float(np.ptp(c[:, :2], axis=0).max()) or 1.0
    tip = c[:, :2] + axis[:, :2] / np.linalg.norm(axis[:, :2], axis=1, keepdims=True).clip(1e-9) * 0.03 * span
    n = len(c)
    colors = plt.cm.viridis(np.linspace(0, 1, n))
    for i in range(n):
        ax.plot([c[i, 0], tip[i, 0]], [c[i, 1], tip[i, 1]], color=colors[i], lw=1, zorder=3)
    ax.scatter(c[:, 0], c[:, 1], c=np.arange(n), cmap="viridis", s=10, zorder=4)
    for m in marks:
        if 0 < m <= n:
            ax.annotate(f"view {m - 1}", c[m - 1, :2], xytext=(6, 6), textcoords="offset points", fontsize=8)
    pad = 0.05 * span
    ax.set_xlim(c[:, 0].min() - 4 * pad, c[:, 0].max() + 4 * pad)
    ax.set_ylim(c[:, 1].min() - 4 * pad, c[:, 1].max() + 4 * pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return out
