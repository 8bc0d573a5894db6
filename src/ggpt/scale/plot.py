"""The scaling plot of ``ggpt bench scale`` (``docs/scaling.png``): time per stage and peak memory against views."""

from __future__ import annotations

from pathlib import Path

# (label, function of a row giving seconds or None)
STAGE_LINES = (
    ("prior loading", lambda r: r.get("time_prior_s")),
    ("matching", lambda r: r.get("time_matching_s")),
    ("BA + DLT + guidance", lambda r: None if r.get("time_sfm_s") is None or r.get("time_matching_s") is None
     else r["time_sfm_s"] - r["time_matching_s"]),
    ("refinement", lambda r: r.get("time_refine_s")),
    ("outputs", lambda r: r.get("time_outputs_s")),
    ("total", lambda r: r.get("time_total_s")),
)
TIME_BAR_S = 600.0  # 10 minutes for 50 views (issue 12)
MEM_BARS_GB = (16.0, 24.0)  # 50 views / 100 views (issue 12)


def plot_scaling(rows: list[dict], path: str | Path, title: str | None = None) -> Path:
    """One row of two panels per family: seconds per stage (log-log) and peak memory (GB) against views.

    Rows with pair selection are solid, exhaustive (``all_pairs``) rows dashed; failed runs and n/a
    values leave gaps. The 10 min line is drawn on the time panel, 16 GB and 24 GB on the memory panel.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    families = sorted({r["family"] for r in rows}) or ["(no runs)"]
    fig, axes = plt.subplots(len(families), 2, figsize=(11, 4 * len(families)), squeeze=False)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for (ax_t, ax_m), fam in zip(axes, families):
        for exhaustive, style in ((False, "-"), (True, "--")):
            rs = sorted((r for r in rows if r["family"] == fam and bool(r["all_pairs"]) == exhaustive),
                        key=lambda r: r["views"])
            if not rs:
                continue
            if exhaustive:  # one legend entry for every dashed line
                for ax in (ax_t, ax_m):
                    ax.plot([], [], "k--", label="all pairs (dashed)")
            for c, (label, get) in enumerate(STAGE_LINES):
                pts = [(r["views"], get(r)) for r in rs if get(r) is not None and get(r) > 0]
                if pts:
                    ax_t.plot(*zip(*pts), style, marker="o", color=colors[c % len(colors)], label=None if exhaustive else label,
                              linewidth=2.5 if label == "total" else 1.5)
            pts = [(r["views"], r["peak_mem_gb"]) for r in rs if r.get("peak_mem_gb") is not None]
            if pts:
                ax_m.plot(*zip(*pts), style, marker="o", color="k", label=None if exhaustive else "whole run", linewidth=2)
            for c, stage in enumerate(("prior", "grounding", "refine", "outputs")):
                key = f"peak_mem_{stage}_gb"
                pts = [(r["views"], r[key]) for r in rs if r.get(key) is not None]
                if pts:
                    ax_m.plot(*zip(*pts), style, marker=".", color=colors[(c + 1) % len(colors)], alpha=0.7,
                              label=None if exhaustive else f"during {stage}", linewidth=1)
        ax_t.axhline(TIME_BAR_S, color="r", linestyle=":", label="10 min")
        for gb, ls in zip(MEM_BARS_GB, (":", "-.")):
            ax_m.axhline(gb, color="r", linestyle=ls, label=f"{gb:g} GB")
        ax_t.set(xscale="log", yscale="log", xlabel="views", ylabel="seconds", title=f"{fam}: time per stage")
        ax_m.set(xscale="log", xlabel="views", ylabel="peak RSS (GB)", title=f"{fam}: peak memory", ylim=(0, None))
        for ax in (ax_t, ax_m):
            views = sorted({r["views"] for r in rows if r["family"] == fam})
            if views:
                ax.set_xticks(views, [str(v) for v in views])
                ax.minorticks_off()
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=7, loc="upper left")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
