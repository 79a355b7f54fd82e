"""The figure of a replayed row (`jaxmpc replay`, and the report's flagged rows).

Panels, against time: the tracked signal (solid, one colour per joint) and its
reference (black dashes); the tracking error; the current u; its step change du;
and, for the cable robot, the six cable tensions with the zero line (a tension
below it is a cable pushing: "slack_cable"). A red dotted line marks where a run
diverged (from there on the loop is frozen). With an overlay, the other controller
on the same variant is drawn in the same colours, dotted and lighter.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jaxmpc.plots.common import figure, save


def divergence_time(r) -> float | None:
    """When the replay `r` left its error bound (None when it did not diverge)."""
    if not bool(r.metrics.diverged):
        return None
    tr = r.metrics.traces
    err = np.asarray(tr.y) - np.asarray(tr.ref)
    bad = ~np.all(np.isfinite(err) & (np.abs(err) < r.cfg.bound), axis=-1)
    return float(np.asarray(tr.t)[np.argmax(bad)]) if bad.any() else None


def title_of(r) -> str:
    """Two lines: what ran, and whether the replay matched the stored row."""
    v = r.variant
    axes = ", ".join(f"{k}={val:.4g}" if isinstance(val, float) else f"{k}={val}"
                     for k, val in v.items() if k not in ("row", "variant", "controller"))
    status = r.replayed["status"]
    return (f"row {v['row']}: {v['controller']}, {r.cfg.plant} {r.cfg.task}, variant "
            f"{v['variant']}, status {status}\n{axes}\n{r.verdict()}")


def _draw(axes, r, style: dict, label: str, with_reference: bool) -> None:
    tr = r.metrics.traces
    t, y, ref, u = (np.asarray(a) for a in (tr.t, tr.y, tr.ref, tr.u))
    du = np.diff(u, axis=0, prepend=u[:1])
    colours = [f"C{j}" for j in range(y.shape[1])]
    for j, c in enumerate(colours):
        name = f"{label} (a colour per joint)" if y.shape[1] > 1 else label
        axes[0].plot(t, y[:, j], color=c, label=name if j == 0 else None, **style)
        if with_reference:
            axes[0].plot(t, ref[:, j], color="k", ls="--", lw=0.7,
                         label="reference" if j == 0 else None)
        axes[1].plot(t, y[:, j] - ref[:, j], color=c, **style)
        axes[2].plot(t, u[:, j], color=c, **style)
        axes[3].plot(t, du[:, j], color=c, **style)
    if len(axes) > 4:
        tension = np.asarray(tr.tension)
        for i in range(tension.shape[1]):
            axes[4].plot(t, tension[:, i], color=f"C{i}",
                         label=f"{label} cable {i}" if style.get("ls") != ":" else None, **style)
        k, i = np.unravel_index(np.argmin(tension), tension.shape)
        if tension[k, i] < 0:  # where a cable pushed hardest
            axes[4].plot(t[k], tension[k, i], "kv", ms=6)
            axes[4].annotate(f"{label}: cable {i} pushes {-tension[k, i]:.3g} N at t = {t[k]:.3g} s",
                             (t[k], tension[k, i]), fontsize=7, xytext=(8, 2),
                             textcoords="offset points")
    t_div = divergence_time(r)
    if t_div is not None:
        for ax in axes:
            ax.axvline(t_div, color="r", ls=":", lw=1.2)
        axes[0].text(t_div, axes[0].get_ylim()[1], f" {label} diverged", color="r",
                     va="top", fontsize=7)


def replay_figure(r, path: str | Path) -> Path:
    """Writes the figure of the replay `r` (a `jaxmpc.sweep.replay.Replay`) as PNG."""
    robot = r.cfg.plant == "cable_robot"
    unit = "rad/s" if r.cfg.task == "velocity" else "rad"
    n_panels = 5 if robot else 4
    fig = figure(figsize=(9, 1.9 * n_panels + 0.9))
    axes = fig.subplots(n_panels, 1, sharex=True)
    ctrl = r.variant["controller"]
    _draw(axes, r, {"lw": 1.1}, ctrl, True)
    if r.overlay is not None:
        _draw(axes, r.overlay, {"lw": 1.0, "ls": ":", "alpha": 0.8},
              r.overlay.variant["controller"], False)
    signal = "joint velocity" if r.cfg.task == "velocity" else "joint angle"
    labels = [f"{signal} [{unit}]", f"error [{unit}]", "current u [A]", "du per step [A]"]
    if robot:
        axes[4].axhline(0.0, color="k", lw=1.0)
        labels.append("cable tension [N]")
    for ax, label in zip(axes, labels):
        ax.set_ylabel(label, fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="best")
    if robot:
        axes[4].legend(fontsize=6, ncol=6, loc="upper right")
    axes[-1].set_xlabel("time [s]")
    note = f" (dotted: {r.overlay.variant['controller']}, {r.overlay.verdict()})" if r.overlay else ""
    fig.suptitle(title_of(r) + note, fontsize=8)
    return save(fig, path)


__all__ = ["divergence_time", "replay_figure", "title_of"]
