"""Summaries and plots of a sweep's results table (`jaxmpc report RESULTS`).

Plots (PNG, matplotlib Agg):
  * heatmap_<axis>.png: mean RMS tracking error of the MPC over H_p x each
    other grid axis (flagged variants excluded; a cell with none left is blank);
  * stability_<axis>.png: the fraction of diverged variants over the same grid;
  * mpc_vs_pid_payload.png: both controllers' RMS error across payload mass;
  * smoothness.png: RMS du against RMS error, per controller (the trade-off).
Flagged variants (status diverged, slack_cable or fk_not_converged) never
enter a mean, a median or a comparison: they are counted separately, so no
summary number comes from a run that diverged, pushed a cable or lost its FK.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

METRICS = ("rms_error", "max_error", "overshoot", "settling_time", "rms_current", "rms_du",
           "min_tension")


def load(results: str | Path):
    """The results table as a pandas DataFrame (a folder or a .parquet file)."""
    import pandas as pd

    path = Path(results)
    if path.is_dir():
        path = path / "results.parquet"
    if not path.exists():
        raise FileNotFoundError(f"{path}: no results table (did the sweep finish?)")
    return pd.read_parquet(path)


def usable(df):
    """The rows whose status is "ok" (not diverged, no slack cable, FK converged)."""
    return df[df["status"] == "ok"]


def summary(df) -> str:
    """A text table: per controller, the status counts and the medians of the
    metrics over the unflagged (status "ok") variants."""
    lines = []
    header = f"{'controller':<10} {'variants':>8} {'ok':>7} {'diverged':>8} {'slack':>6} {'fk_fail':>7}"
    header += "".join(f" {m:>13}" for m in METRICS)
    lines.append(header)
    for ctrl, g in df.groupby("controller", sort=True):
        counts = g["status"].value_counts()
        good = usable(g)
        row = (f"{ctrl:<10} {len(g):>8} {counts.get('ok', 0):>7} {counts.get('diverged', 0):>8} "
               f"{counts.get('slack_cable', 0):>6} {counts.get('fk_not_converged', 0):>7}")
        row += "".join(f" {np.median(good[m]) if len(good) else float('nan'):>13.4g}"
                       for m in METRICS)
        lines.append(row)
    lines.append("(medians over the ok variants only: diverged, slack_cable and fk_not_converged "
                 "variants are excluded; errors in rad or rad/s by task)")
    return "\n".join(lines)


def _axes(df) -> list[str]:
    skip = {"variant", "controller", "status", "diverged", "sse", *METRICS, "rms_error_worst",
            "max_fk_residual"}
    from pandas.api.types import is_numeric_dtype

    # String axes (e.g. reference = linear / preview) are not heatmap coordinates.
    return [c for c in df.columns if c not in skip and df[c].nunique() > 1
            and is_numeric_dtype(df[c])]


def _grid_plot(df, x: str, y: str, value, title: str, path: Path, cmap: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    xs, ys = np.sort(df[x].unique()), np.sort(df[y].unique())
    Z = np.full((len(ys), len(xs)), np.nan)
    for (xv, yv), g in df.groupby([x, y]):
        Z[np.searchsorted(ys, yv), np.searchsorted(xs, xv)] = value(g)
    fig, ax = plt.subplots(figsize=(6, 4.2))
    im = ax.imshow(Z, origin="lower", aspect="auto", cmap=cmap,
                   extent=(-0.5, len(xs) - 0.5, -0.5, len(ys) - 0.5))
    ax.set_xticks(range(len(xs)), [f"{v:g}" for v in xs], rotation=45)
    ax.set_yticks(range(len(ys)), [f"{v:g}" for v in ys])
    ax.set_xlabel(x)
    ax.set_ylabel(y)
    ax.set_title(title)
    fig.colorbar(im, ax=ax)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plots(df, out_dir: str | Path) -> list[Path]:
    """Writes the report's PNGs into `out_dir`; returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    axes = _axes(df)
    mpc = df[df["controller"] == "mpc"]
    if "Hp" in axes and len(mpc):
        others = [a for a in axes if a != "Hp" and df[a].nunique() <= 40] or []
        for other in others:
            def mean_ok(g):
                ok = usable(g)
                return np.log10(ok["rms_error"].mean()) if len(ok) else np.nan

            p = out / f"heatmap_{other}.png"
            _grid_plot(mpc, "Hp", other, mean_ok, "MPC: log10 mean RMS error (flagged excluded)",
                       p, "viridis")
            written.append(p)
            p = out / f"stability_{other}.png"
            _grid_plot(mpc, "Hp", other, lambda g: g["diverged"].mean(),
                       "MPC: fraction diverged", p, "magma")
            written.append(p)
    if "payload.mass" in df.columns:
        fig, ax = plt.subplots(figsize=(6, 4))
        for ctrl, g in df.groupby("controller"):
            ok = usable(g)
            bins = np.unique(np.quantile(g["payload.mass"], np.linspace(0, 1, 11)))
            idx = np.digitize(ok["payload.mass"], bins[1:-1])
            centers = [ok["payload.mass"][idx == i].mean() for i in range(len(bins) - 1)]
            means = [ok["rms_error"][idx == i].mean() for i in range(len(bins) - 1)]
            ax.plot(centers, means, "o-", label=ctrl)
        ax.set_xlabel("payload mass [kg]")
        ax.set_ylabel("mean RMS error (ok variants)")
        ax.set_yscale("log")
        ax.legend()
        ax.set_title("MPC against PID across payload")
        fig.tight_layout()
        p = out / "mpc_vs_pid_payload.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        written.append(p)
    fig, ax = plt.subplots(figsize=(6, 4))
    for ctrl, g in df.groupby("controller"):
        ok = usable(g)
        ax.scatter(ok["rms_error"], ok["rms_du"], s=4, alpha=0.5, label=ctrl)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("RMS tracking error")
    ax.set_ylabel("RMS du [A]")
    ax.set_title("Control smoothness against tracking (ok variants)")
    ax.legend()
    fig.tight_layout()
    p = out / "smoothness.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    written.append(p)
    return written


def report(results: str | Path, out_dir: str | Path | None = None) -> tuple[str, list[Path]]:
    """Summary text and plots for a results folder (plots go beside the table)."""
    df = load(results)
    base = Path(results) if Path(results).is_dir() else Path(results).parent
    return summary(df), plots(df, out_dir or base / "plots")
