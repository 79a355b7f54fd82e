"""The seed paper's figures, simulated (`jaxmpc reproduce`): Fig. 2 (pendulum speed
under velocity steps), Figs. 4 and 5 (robot joint errors and currents), Fig. 6 (one
motor at the end of the move). Each takes a result of
`reproduce.run_experiment`."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jaxmpc.plots.common import figure, save


def plot_pendulum(r: dict, path: Path, fits: dict | None = None) -> None:
    """Fig. 2: speed and reference vs time, and the speed error, MPC vs PID."""
    fig = figure(figsize=(9, 6))
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    tr_m, tr_p = r["mpc"].traces, r["pid"].traces
    ax1.plot(tr_p.t, tr_p.ref[:, 0], "k--", lw=1.2, label="reference")
    ax1.plot(tr_p.t, tr_p.y[:, 0], color="tab:red", lw=0.9, label="PID")
    ax1.plot(tr_m.t, tr_m.y[:, 0], color="tab:blue", lw=0.9, label=f"MPC (H_p = {r['spec'].Hp:g})")
    ax1.set_ylabel("speed [rad/s]")
    ax1.legend(loc="best", fontsize=8)
    ax1.set_title("Fig. 2 (simulated): direct-drive pendulum, velocity steps")
    ax2.plot(tr_p.t, tr_p.y[:, 0] - tr_p.ref[:, 0], color="tab:red", lw=0.8, label="PID")
    ax2.plot(tr_m.t, tr_m.y[:, 0] - tr_m.ref[:, 0], color="tab:blue", lw=0.8, label="MPC")
    ax2.set_ylim(-1.0, 1.0)
    ax2.set_ylabel("speed error [rad/s]\n(clipped to +-1)")
    ax2.set_xlabel("time [s]")
    if fits:
        ax2.set_title(f"fitted sin(theta) error amplitude: PID {fits['pid']:.3g} rad/s, "
                      f"MPC {fits['mpc']:.3g} rad/s", fontsize=9)
    ax2.legend(loc="best", fontsize=8)
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
    save(fig, path)


def plot_robot(r: dict, path: Path, title: str, unit: str) -> None:
    """Figs. 4 and 5: the six joints' error (top) and currents (bottom),
    PID (left) and MPC (right), on shared axes."""
    fig = figure(figsize=(11, 7))
    axs = fig.subplots(2, 2, sharex=True)
    for col, c in enumerate(("pid", "mpc")):
        tr = r[c].traces
        label = "PID" if c == "pid" else f"MPC (H_p = {r['spec'].Hp:g})"
        err = tr.y - tr.ref
        for j in range(err.shape[1]):
            axs[0, col].plot(tr.t, err[:, j], lw=0.8, label=f"motor {j + 1}")
            axs[1, col].plot(tr.t, tr.u[:, j], lw=0.6)
        axs[0, col].set_title(f"{label}: error", fontsize=10)
        axs[1, col].set_title(f"{label}: control input", fontsize=10)
        axs[1, col].set_xlabel("time [s]")
        for ax in axs[:, col]:
            ax.axvline(r["move_end"], color="k", lw=0.6, ls=":")
            ax.grid(alpha=0.3)
    for row in range(2):
        lo = min(axs[row, 0].get_ylim()[0], axs[row, 1].get_ylim()[0])
        hi = max(axs[row, 0].get_ylim()[1], axs[row, 1].get_ylim()[1])
        for col in range(2):
            axs[row, col].set_ylim(lo, hi)
    axs[0, 0].set_ylabel(f"error [{unit}]")
    axs[1, 0].set_ylabel("current [A]")
    axs[0, 1].legend(loc="best", fontsize=7, ncol=2)
    fig.suptitle(title)
    save(fig, path)


def plot_overshoot(r: dict, path: Path) -> None:
    """Fig. 6: one motor's position (the PID's worst overshoot) over the whole
    move (left), and its deviation from the final reference around the end of
    the move (right, zoomed to the overshoot's scale), PID vs MPC."""
    tr_p, tr_m = r["pid"].traces, r["mpc"].traces
    j = int(np.argmax(r["pid"].overshoot))
    t = np.asarray(tr_p.t)
    t_end = r["move_end"]
    zoom = r["spec"].zoom or (t_end - 0.15, t_end + 0.5)
    sel = (t >= zoom[0]) & (t <= zoom[1])
    if sel.sum() < 2:  # run shorter than the zoom window (quick mode)
        sel = np.ones_like(t, bool)
    k_end = min(int(round(t_end / r["spec"].Ts)), len(t) - 1)
    final = float(tr_p.ref[k_end, j])
    count = 2 * np.pi / r["spec"].counts_per_rev
    fig = figure(figsize=(11, 4.5))
    ax1, ax2 = fig.subplots(1, 2)
    ax1.plot(t, tr_p.ref[:, j], "k--", lw=1.2, label="reference")
    ax1.plot(t, tr_p.y[:, j], color="tab:red", lw=1.0, label="PID")
    ax1.plot(t, tr_m.y[:, j], color="tab:blue", lw=1.0, label="MPC")
    ax1.set_ylabel(f"motor {j + 1} angle [rad]")
    ax1.set_title(f"motor {j + 1}: whole move", fontsize=10)
    ax1.legend(loc="best", fontsize=8)
    mrad = lambda x: 1e3 * (np.asarray(x) - final)  # noqa: E731
    ax2.plot(t[sel], mrad(tr_p.ref[sel, j]), "k--", lw=1.2, label="reference")
    ax2.plot(t[sel], mrad(tr_p.y[sel, j]), color="tab:red", lw=1.0, label="PID")
    ax2.plot(t[sel], mrad(tr_m.y[sel, j]), color="tab:blue", lw=1.0, label="MPC")
    for sgn in (-1, 1):
        ax2.axhline(sgn * 1e3 * count, color="0.5", lw=0.6, ls=":")
    scale = 1e3 * max(float(np.max(r["pid"].overshoot)), float(np.max(r["mpc"].overshoot)),
                      2 * count)
    ax2.set_ylim(-4 * scale, 4 * scale)
    ax2.set_ylabel(f"motor {j + 1} angle - final reference [mrad]")
    ax2.set_title(f"end of the move (dotted: +-1 encoder count)\novershoot after t = {t_end:g} s: "
                  f"PID {float(r['pid'].overshoot[j]):.3g} rad, MPC "
                  f"{float(r['mpc'].overshoot[j]):.3g} rad", fontsize=9)
    ax2.legend(loc="best", fontsize=8)
    for ax in (ax1, ax2):
        ax.axvline(t_end, color="k", lw=0.6, ls=":")
        ax.set_xlabel("time [s]")
        ax.grid(alpha=0.3)
    fig.suptitle("Fig. 6 (simulated): position control, one motor at the end of the move")
    save(fig, path)


__all__ = ["plot_overshoot", "plot_pendulum", "plot_robot"]
