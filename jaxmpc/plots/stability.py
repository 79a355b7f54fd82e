"""Heatmaps of a stability map (`jaxmpc stability`): rho over H_p x each mismatch axis
(without an H_p axis: over the first axis x each other one)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jaxmpc.plots.common import at_nominal, figure, save, varying_axes

MAP_COLUMNS = {"variant", "controller", "Hp", "rho", "rho_all", "lam_re", "lam_im", "f_osc",
               "residual", "residual0", "offset", "u_margin", "predicted_unstable",
               "fixed_point", "n_states", "quantize"}
"""Columns of a map table that are not mismatch axes."""


def map_axes(df) -> list[str]:
    """The mismatch axes of a map table: numeric axis columns other than Hp
    with more than one value."""
    return varying_axes(df, MAP_COLUMNS)


def axis_label(axis: str) -> str:
    """An axis name with what its values mean (`jaxmpc.variants`)."""
    if axis == "Hp":
        return "H_p"
    if axis.startswith("model."):
        return axis + " (relative model error)"
    if axis.startswith("plant."):
        return axis + " (relative, truth)"
    units = {"payload.mass": "kg", "payload.inertia": "kg m^2", "model.geometry_mm": "mm",
             "sensor.noise_std": "rad", "sensor.counts_per_rev": "counts/rev"}
    return f"{axis} [{units[axis]}]" if axis in units else axis


def _mark_observed(ax, observed, axis: str, x: str = "Hp") -> None:
    """Marks the variants observed unstable: x without quantisation, + with."""
    drawn = False
    for q, marker in ((False, "x"), (True, "+")):
        hit = observed[(observed["quantize"] == q) & observed["unstable_observed"]]
        if len(hit):
            drawn = True
            ax.scatter(hit[x], hit[axis], marker=marker, s=14, c="k", linewidths=0.8,
                       label=f"observed unstable ({'quantised' if q else 'exact'})")
    if drawn:
        ax.legend(loc="upper right", fontsize=7)


def _panel(fig, ax, sub, axis: str, how: str, ctrl: str, norm, vmin: float, vmax: float,
           x: str = "Hp") -> None:
    piv = sub.pivot_table(index=axis, columns=x, values="rho", aggfunc="max")
    hp, ys, Z = piv.columns.to_numpy(float), piv.index.to_numpy(float), piv.to_numpy()
    im = ax.pcolormesh(hp, ys, np.clip(Z, vmin, vmax), norm=norm, cmap="RdBu_r",
                       shading="nearest")
    if Z.shape[0] > 1 and Z.shape[1] > 1 and np.nanmin(Z) < 1 < np.nanmax(Z):
        ax.contour(hp, ys, Z, levels=[1.0], colors="k", linewidths=1.8)
    if np.nanmax(Z) - np.nanmin(Z) < 1e-6:
        ax.text(0.5, 0.5, f"rho = {np.nanmax(Z):.5f} everywhere", ha="center", va="center",
                transform=ax.transAxes)
    ax.set_xlabel(axis_label(x))
    ax.set_ylabel(axis_label(axis))
    ax.set_title(f"{ctrl}: rho, {how}", fontsize=9)
    fig.colorbar(im, ax=ax, label="spectral radius (clipped)")


def plot_map(df, out_dir: str | Path, observed=None, *, vmin: float = 0.5,
             vmax: float = 1.5) -> list[Path]:
    """Heatmaps of rho over H_p x each mismatch axis, one PNG per axis, with a
    row of panels per controller (without H_p in the table, the first varying
    axis takes its place): the other axes at their value nearest 0,
    and the worst case (max rho) over the other axes. The predicted boundary
    rho = 1 is drawn as a contour; with `observed` (a validation table) the
    variants observed unstable (at the nominal others) are marked: x without
    quantisation, + with.

    Returns the written paths.
    """
    from matplotlib.colors import TwoSlopeNorm

    out = Path(out_dir)
    axes = map_axes(df)
    if "Hp" in df.columns:
        x = "Hp"
    elif axes:
        x, axes = axes[0], axes[1:]
    else:
        return []
    controllers = sorted(df["controller"].unique())
    norm = TwoSlopeNorm(vcenter=1.0, vmin=vmin, vmax=vmax)
    written = []
    for axis in axes:
        others = [a for a in axes if a != axis]
        fig = figure(figsize=(11, 3.6 * len(controllers)))
        panels = fig.subplots(len(controllers), 2, squeeze=False)
        for r, ctrl in enumerate(controllers):
            g = df[df["controller"] == ctrl]
            worst = "worst case over " + (", ".join(others) or "-")
            _panel(fig, panels[r, 0], at_nominal(g, others, g), axis, "others at nominal", ctrl,
                   norm, vmin, vmax, x)
            _panel(fig, panels[r, 1], g, axis, worst, ctrl, norm, vmin, vmax, x)
            if observed is not None:
                obs = at_nominal(observed[observed["controller"] == ctrl], others, g)
                _mark_observed(panels[r, 0], obs, axis, x)
        fig.suptitle("Closed-loop spectral radius; black line: predicted boundary rho = 1")
        written.append(save(fig, out / f"stability_map_{axis.replace('.', '_')}.png"))
    if not axes:  # one axis only: rho against it
        fig = figure(figsize=(6, 4))
        ax = fig.subplots()
        for ctrl in controllers:
            g = df[df["controller"] == ctrl].sort_values(x)
            ax.plot(g[x], g["rho"], "o-", ms=3, label=ctrl)
        ax.axhline(1.0, color="k", lw=1)
        ax.set_xlabel(axis_label(x))
        ax.set_ylabel("spectral radius")
        ax.legend()
        written.append(save(fig, out / f"stability_map_{x.replace('.', '_')}.png"))
    return written


__all__ = ["MAP_COLUMNS", "axis_label", "map_axes", "plot_map"]
