"""The figure of `jaxmpc compare`: tracking error against RMS du, per family and front."""

from __future__ import annotations

from pathlib import Path

import numpy as np

COLOURS = {"pid": "tab:blue", "mpc": "tab:red"}


def fronts_figure(path, spec, screens, fronts, kinds, unit: str) -> Path:
    """One panel per front kind (nominal, CVaR): every feasible candidate (screened or refined)
    (dots), each family's non-dominated front (steps), the points the du weights
    pick (rings). Log-log axes."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    path = Path(path)
    fig = Figure(figsize=(5.2 * len(kinds), 4.4), constrained_layout=True)
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(kinds), squeeze=False)[0]
    for ax, k in zip(axes, kinds):
        for fam in spec.families:
            fd = fronts[k][fam]
            c = COLOURS.get(fam, None)
            f = fd["feasible"]
            ax.scatter(fd["du"][f], fd["err"][f], s=5, color=c, alpha=0.18, lw=0)
            nd = fd["nondominated"]
            if nd.size:
                ax.step(fd["du"][nd], fd["err"][nd], where="post", color=c, lw=1.6,
                        label=f"{fam.upper()} front ({int(np.sum(f))} feasible of "
                              f"{f.size})")
            picks = sorted({p for p in fd["picks"] if p >= 0})
            if picks:
                ax.scatter(fd["du"][picks], fd["err"][picks], s=42, facecolors="none",
                           edgecolors=c, lw=1.2, label=f"{fam.upper()}: picked by a du weight")
        if any(np.any(fronts[k][f]["feasible"]) for f in spec.families):
            ax.set_xscale("log")
            ax.set_yscale("log")
            # Narrow log ranges label their minor ticks, which overlap: label decades only.
            from matplotlib.ticker import NullFormatter

            ax.xaxis.set_minor_formatter(NullFormatter())
            ax.yaxis.set_minor_formatter(NullFormatter())
        else:
            ax.text(0.5, 0.5, "no feasible candidate", ha="center", transform=ax.transAxes)
        ax.set_xlabel("RMS du [A]" + ("" if k == "nominal" else " (CVaR)"))
        ax.set_ylabel(f"RMS tracking error [{unit}]" + ("" if k == "nominal" else " (CVaR)"))
        title = ("nominal" if k == "nominal"
                 else f"CVaR$_{{{spec.compare['alpha']:g}}}$ over the distribution")
        ax.set_title(f"{spec.compare['plant']} {spec.compare['task']}: {title}", fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    fig.savefig(path, dpi=130)
    return path


__all__ = ["fronts_figure"]
