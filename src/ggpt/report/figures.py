"""The report's pictures, drawn with matplotlib (Agg) and returned as base64 PNG strings.

Each function takes plain arrays and returns one figure; none reads files or knows the HTML.
"""

from __future__ import annotations

import base64
import io

import numpy as np

DPI = 80


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def png_base64(fig) -> str:
    """Base64 of the figure as PNG (the figure is closed)."""
    plt = _plt()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI, bbox_inches="tight")
    plt.close(fig)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def image_base64(image: np.ndarray, width: int = 160) -> str:
    """A (H, W, 3) float image in [0, 1] as a base64 PNG thumbnail ``width`` pixels wide."""
    from PIL import Image

    a = (np.clip(image, 0, 1) * 255 + 0.5).astype(np.uint8)
    im = Image.fromarray(a)
    im = im.resize((width, max(1, round(im.height * width / im.width))), Image.BILINEAR)
    buf = io.BytesIO()
    im.save(buf, format="PNG")
    return base64.b64encode(buf.getvalue()).decode("ascii")


def _small(m: np.ndarray, width: int = 200) -> np.ndarray:
    """Every k-th pixel of a map (H, W), so that at most ``width`` columns are drawn."""
    k = max(1, int(np.ceil(m.shape[-1] / width)))
    return m[..., ::k, ::k]


def _grid(n: int, cols: int = 4):
    plt = _plt()
    cols = min(cols, n)
    rows = (n + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(2.6 * cols, 2.1 * rows), squeeze=False)
    for ax in axes.flat:
        ax.axis("off")
    return fig, list(axes.flat)


def timings_figure(timings: dict[str, float]) -> str:
    """Horizontal bars of the seconds per stage."""
    plt = _plt()
    names = list(timings)
    fig, ax = plt.subplots(figsize=(6, 0.35 * len(names) + 0.8))
    ax.barh(names[::-1], [timings[k] for k in names][::-1], color="#4a7ab5")
    ax.set_xlabel("seconds")
    return png_base64(fig)


def per_view_bars(names: list[str], series: dict[str, np.ndarray], ylabel: str) -> str:
    """Grouped bars per view (e.g. matching coverage and guidance density, in percent)."""
    plt = _plt()
    n, k = len(names), len(series)
    fig, ax = plt.subplots(figsize=(max(4, 0.6 * n + 1), 2.8))
    x = np.arange(n)
    width = 0.8 / k
    for j, (label, values) in enumerate(series.items()):
        ax.bar(x + (j - (k - 1) / 2) * width, values, width, label=label)
    ax.set_xticks(x, names, rotation=45 if n > 6 else 0, ha="right" if n > 6 else "center", fontsize=8)
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=8, loc="lower right", bbox_to_anchor=(1, 1), ncol=k, frameon=False)
    return png_base64(fig)


def maps_figure(maps: np.ndarray, names: list[str], title: str, cmap: str = "viridis",
                vmin: float | None = None, vmax: float | None = None, label: str = "") -> str:
    """One image per view (N, H, W) in a grid with one shared colour scale."""
    plt = _plt()
    maps = _small(maps)
    fig, axes = _grid(len(maps))
    finite = maps[np.isfinite(maps)]
    vmin = float(np.percentile(finite, 2)) if vmin is None and finite.size else vmin
    vmax = float(np.percentile(finite, 98)) if vmax is None and finite.size else vmax
    im = None
    for ax, m, name in zip(axes, maps, names):
        im = ax.imshow(m, cmap=cmap, vmin=vmin, vmax=vmax)
        ax.set_title(name, fontsize=8)
    fig.suptitle(title, fontsize=10)
    if im is not None:
        fig.colorbar(im, ax=axes, shrink=0.8, label=label)
    return png_base64(fig)


def error_maps_figure(before: np.ndarray, after: np.ndarray, names: list[str], vmax_cm: float = 10.0) -> str:
    """Per-view point error (cm) of the prior (top row) and of the refinement (bottom row); NaN = no GT."""
    plt = _plt()
    n = len(names)
    before, after = _small(before), _small(after)
    aspect = before.shape[1] / before.shape[2]
    fig, axes = plt.subplots(2, n, figsize=(2.2 * n, 2 * 2.2 * aspect + 0.6), squeeze=False)
    im = None
    for j in range(n):
        for i, (maps, label) in enumerate(((before, "prior"), (after, "refined"))):
            ax = axes[i, j]
            im = ax.imshow(maps[j], cmap="magma_r", vmin=0, vmax=vmax_cm)
            ax.set_xticks([])
            ax.set_yticks([])
            if i == 0:
                ax.set_title(names[j], fontsize=8)
            if j == 0:
                ax.set_ylabel(label)
    fig.colorbar(im, ax=axes, shrink=0.8, label="point error (cm)")
    return png_base64(fig)


def up_axis(extrinsics: np.ndarray) -> np.ndarray:
    """The scene's up direction: minus the mean of the cameras' y (down) axes, unit length."""
    down = extrinsics[:, 1, :3].mean(0)
    return -down / max(np.linalg.norm(down), 1e-12)


def top_view_basis(extrinsics: np.ndarray) -> np.ndarray:
    """(2, 3) two horizontal axes: the mean viewing direction projected off the up axis, and the side."""
    up = up_axis(extrinsics)
    fwd = extrinsics[:, 2, :3].mean(0)
    fwd = fwd - up * (fwd @ up)
    if np.linalg.norm(fwd) < 1e-9:
        fwd = np.cross(up, [1.0, 0, 0]) if abs(up[0]) < 0.9 else np.cross(up, [0, 1.0, 0])
    fwd = fwd / np.linalg.norm(fwd)
    side = np.cross(fwd, up)
    return np.stack([side, fwd])


def camera_layout_figure(cameras: dict[str, np.ndarray], points: np.ndarray | None, names: list[str]) -> str:
    """The cameras seen from above (along the scene's up axis), with their viewing directions.

    Args:
        cameras: label -> (N, 4, 4) world-to-camera, all in one frame (the first sets the axes).
        points: (M, 3) a sample of X_s to draw in grey, or None.
    """
    plt = _plt()
    first = next(iter(cameras.values()))
    B = top_view_basis(first)
    fig, ax = plt.subplots(figsize=(5, 5))
    if points is not None and len(points):
        p2 = points @ B.T
        ax.scatter(p2[:, 0], p2[:, 1], s=0.5, c="#bbbbbb", alpha=0.6, linewidths=0)
    colors = ["#888888", "#d62728", "#1f77b4"]
    centres_all = []
    for (label, E), color in zip(cameras.items(), colors):
        c = -np.einsum("nji,nj->ni", E[:, :3, :3], E[:, :3, 3])
        centres_all.append(c)
        c2, d2 = c @ B.T, E[:, 2, :3] @ B.T
        scale = max(np.ptp(c2, axis=0).max(), 1e-6) * 0.15
        ax.scatter(c2[:, 0], c2[:, 1], c=color, s=18, label=label, zorder=3)
        ax.quiver(c2[:, 0], c2[:, 1], d2[:, 0] * scale, d2[:, 1] * scale, color=color, angles="xy",
                  scale_units="xy", scale=1, width=0.004, zorder=3)
    c2 = centres_all[-1] @ B.T
    for name, (x, y) in zip(names, c2):
        ax.annotate(name, (x, y), fontsize=7, xytext=(3, 3), textcoords="offset points")
    allc = np.concatenate(centres_all) @ B.T
    span = max(np.ptp(allc, axis=0).max(), 1e-6)
    mid = allc.mean(0)
    ax.set_xlim(mid[0] - span, mid[0] + span)
    ax.set_ylim(mid[1] - span, mid[1] + span)
    ax.set_aspect("equal")
    ax.set_xlabel("side")
    ax.set_ylabel("forward")
    ax.legend(fontsize=8, loc="upper right")
    return png_base64(fig)
