"""Figures of `jaxmpc tune`: the loss curve of every start."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def loss_curve(path: Path, result, title: str) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 4.0))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    h = result.history
    steps = np.arange(h.shape[0])
    for s in range(h.shape[1]):
        ax.plot(steps, h[:, s], lw=0.8, alpha=0.5, color="tab:gray" if s != result.start else
                "tab:blue", label=None)
    ax.plot(steps, np.minimum.accumulate(np.min(h, axis=1)), color="tab:red", lw=1.8,
            label="best so far (all starts)")
    ax.axhline(result.initial_loss, color="k", ls=":", lw=1, label="starting gains")
    if np.all(h > 0):
        ax.set_yscale("log")
    ax.set_xlabel("optimiser step")
    ax.set_ylabel("objective")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
