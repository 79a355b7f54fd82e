"""The reference-preview study: the MPC with linear reference extrapolation (eq. 30)
against true reference preview, across H_p, from a sweep with `reference` and `Hp`
axes (e.g. `sweeps/preview_robot.toml`)."""

from __future__ import annotations

from pathlib import Path

from jaxmpc.plots.common import at_nominal, figure, save, varying_axes
from jaxmpc.sweep.run import METRIC_COLUMNS

PREVIEW_METRICS = (("rms_error", "RMS tracking error"), ("rms_du", "RMS du [A]"),
                   ("overshoot", "overshoot"), ("min_tension", "min cable tension [N]"))


def _load(results):
    if hasattr(results, "columns"):
        return results
    from jaxmpc import report

    return report.load(results)


def preview_table(results, nominal: bool = True):
    """Per (reference, H_p): each metric of `PREVIEW_METRICS` for the MPC rows
    that did not diverge, and the count of diverged rows (a pandas DataFrame).

    With `nominal`, the other numeric axes (e.g. a model error) are held at
    their value nearest 0 and `<metric>_lo` / `<metric>_hi` give the range over
    them; otherwise the metrics are medians over them. `results` is a sweep's
    folder, its results.parquet or the loaded DataFrame, with "reference" and
    "Hp" axes.
    """
    df = _load(results)
    if "reference" not in df.columns or "Hp" not in df.columns:
        raise ValueError(f"{results}: expected a sweep with 'reference' and 'Hp' axes")
    df = df[df["controller"] == "mpc"]
    others = varying_axes(df, {"variant", "controller", "Hp", *METRIC_COLUMNS})
    ok = df[df["status"] != "diverged"]
    cols = [m for m, _ in PREVIEW_METRICS if m in df.columns]
    keys = ["reference", "Hp"]
    if nominal:
        table = at_nominal(ok, others).groupby(keys)[cols].median()
        lo, hi = ok.groupby(keys)[cols].min(), ok.groupby(keys)[cols].max()
        for m in cols:
            table[m + "_lo"], table[m + "_hi"] = lo[m], hi[m]
    else:
        table = ok.groupby(keys)[cols].median()
    table["diverged"] = df.groupby(keys)["diverged"].sum()
    return table.reset_index()


def preview_plot(results, out_png: str | Path) -> Path:
    """Linear extrapolation (eq. 30) against true reference preview across
    H_p: RMS error, RMS du, overshoot and minimum cable tension of the MPC
    (lines: the other axes, e.g. model error, at nominal; bands: their range;
    diverged runs left out), from a sweep's results (folder, parquet or
    DataFrame, as `preview_table`). Returns the path."""
    table = preview_table(results)
    metrics = [(m, label) for m, label in PREVIEW_METRICS if m in table.columns]
    rows = (len(metrics) + 1) // 2
    fig = figure(figsize=(9.5, 3.4 * rows))
    axes = fig.subplots(rows, 2, squeeze=False)
    for ax in axes.flat[len(metrics):]:
        ax.set_visible(False)
    for ax, (m, label) in zip(axes.flat, metrics):
        for ref, style, colour in (("linear", "o-", "C0"), ("preview", "s-", "C3")):
            g = table[table["reference"] == ref].sort_values("Hp")
            if not len(g):
                continue
            ax.plot(g["Hp"], g[m], style, ms=3.5, color=colour, label=ref)
            if m + "_lo" in g.columns:
                ax.fill_between(g["Hp"], g[m + "_lo"], g[m + "_hi"], color=colour, alpha=0.15,
                                lw=0)
        if m in ("rms_error", "rms_du") and (table[[c for c in table.columns
                                                    if c.startswith(m)]] > 0).all().all():
            ax.set_yscale("log")
        if m == "min_tension":
            ax.axhline(0.0, color="k", lw=0.8)
        ax.set_xlabel("H_p")
        ax.set_title(label, fontsize=10)
        ax.legend(fontsize=8)
    fig.suptitle("MPC with linear reference extrapolation vs true preview "
                 "(band: range over the other axes)", fontsize=10)
    return save(fig, out_png)


__all__ = ["PREVIEW_METRICS", "preview_plot", "preview_table"]
