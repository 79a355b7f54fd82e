"""Figures of a sweep's results table (PNG, matplotlib Agg).

  * heatmap_<axis>.png: mean RMS tracking error of the MPC over H_p x each
    other grid axis (flagged variants excluded);
  * stability_<axis>.png: the fraction of diverged variants over the same grid;
  * mpc_vs_pid_payload.png: both controllers' RMS error across payload mass;
  * smoothness.png: RMS du against RMS error, per controller (the trade-off).
Every title says which gains the controllers ran with. Flagged variants (diverged,
slack cable, FK not converged) never enter a mean: they are counted separately.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jaxmpc.sweep import METRIC_COLUMNS

METRICS = ("rms_error", "max_error", "overshoot", "settling_time", "rms_current", "rms_du",
           "min_tension")


MAX_TICKS = 16


def grid_axes(df) -> list[str]:
    """The numeric axes of a results table that vary (heatmap coordinates)."""
    skip = {"variant", "controller", *METRIC_COLUMNS}
    from pandas.api.types import is_numeric_dtype

    # String axes (e.g. reference = linear / preview) are not heatmap coordinates.
    return [c for c in df.columns if c not in skip and df[c].nunique() > 1
            and is_numeric_dtype(df[c])]


def grid_plot(values, xs, ys, x: str, y: str, title: str, path: Path, cmap: str) -> None:
    """A heatmap of `values` (a Series indexed by (x value, y value); a missing cell
    is blank) over the grid xs x ys, saved to `path`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    Z = np.full((len(ys), len(xs)), np.nan)
    if len(values):
        cx, cy = (np.asarray(values.index.get_level_values(i)) for i in (0, 1))
        Z[np.searchsorted(ys, cy), np.searchsorted(xs, cx)] = values.to_numpy()
    fig, ax = plt.subplots(figsize=(6, 4.2))
    im = ax.imshow(Z, origin="lower", aspect="auto", cmap=cmap,
                   extent=(-0.5, len(xs) - 0.5, -0.5, len(ys) - 0.5))
    # At most MAX_TICKS labels per axis: matplotlib's time goes into tick objects.
    for set_ticks, vs, kw in ((ax.set_xticks, xs, {"rotation": 45}), (ax.set_yticks, ys, {})):
        at = range(0, len(vs), max(1, -(-len(vs) // MAX_TICKS)))
        set_ticks(at, [f"{vs[i]:g}" for i in at], **kw)
    ax.set_xlabel(x)
    ax.set_ylabel(y)
    ax.set_title(title)
    fig.colorbar(im, ax=ax)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plots(df, out_dir: str | Path, gains: str = "") -> list[Path]:
    """Writes the report's PNGs into `out_dir`; returns their paths. `gains` (which
    gains each controller ran with) goes into every title."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    axes = grid_axes(df)
    # Log axes need data: a table whose every row is flagged plots empty, linear axes.
    log = "log" if (df["status"] == "ok").any() else "linear"
    mpc = df[df["controller"] == "mpc"]
    if "Hp" in axes and len(mpc):
        others = [a for a in axes if a != "Hp" and df[a].nunique() <= 40] or []
        ok = mpc[(mpc["status"] == "ok").to_numpy()]  # flagged variants never enter a mean
        xs = np.sort(mpc["Hp"].unique())
        for other in others:
            ys, cells = np.sort(mpc[other].unique()), ["Hp", other]
            p = out / f"heatmap_{other}.png"
            grid_plot(np.log10(ok.groupby(cells)["rms_error"].mean()), xs, ys, "Hp", other,
                      "MPC: log10 mean RMS error (flagged excluded)", p, "viridis")
            written.append(p)
            p = out / f"stability_{other}.png"
            grid_plot(mpc.groupby(cells)["diverged"].mean(), xs, ys, "Hp", other,
                      "MPC: fraction diverged", p, "magma")
            written.append(p)
    if "payload.mass" in df.columns:
        fig, ax = plt.subplots(figsize=(6, 4))
        for ctrl, g in df.groupby("controller"):
            ok = g[g["status"] == "ok"]  # flagged variants never enter a mean
            bins = np.unique(np.quantile(g["payload.mass"], np.linspace(0, 1, 11)))
            idx = np.digitize(ok["payload.mass"], bins[1:-1])
            centers = [ok["payload.mass"][idx == i].mean() for i in range(len(bins) - 1)]
            means = [ok["rms_error"][idx == i].mean() for i in range(len(bins) - 1)]
            ax.plot(centers, means, "o-", label=ctrl)
        ax.set_xlabel("payload mass [kg]")
        ax.set_ylabel("mean RMS error (status ok)")
        ax.set_yscale(log)
        ax.legend()
        ax.set_title("MPC against PID across payload" + (f"\n{gains}" if gains else ""), fontsize=8)
        fig.tight_layout()
        p = out / "mpc_vs_pid_payload.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        written.append(p)
    fig, ax = plt.subplots(figsize=(6, 4))
    for ctrl, g in df.groupby("controller"):
        ok = g[g["status"] == "ok"]  # flagged variants never enter a mean
        ax.scatter(ok["rms_error"], ok["rms_du"], s=4, alpha=0.5, label=ctrl)
    ax.set_xscale(log)
    ax.set_yscale(log)
    ax.set_xlabel("RMS tracking error")
    ax.set_ylabel("RMS du [A]")
    ax.set_title("Control smoothness against tracking" + (f"\n{gains}" if gains else ""), fontsize=8)
    ax.legend()
    fig.tight_layout()
    p = out / "smoothness.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    written.append(p)
    return written
