"""The paper's three qualitative findings, judged on a run, and the numbers behind
them: (1) the pendulum's gravity-driven sinusoidal error, (2) smoothness of the
control (RMS of du), (3) overshoot at the end of the move. The rules are stated in
`findings`, before the run, not tuned to it."""

from __future__ import annotations

import numpy as np

from jaxmpc import rollout as ro


def experiment(results: list[dict], plant: str, task: str | None = None) -> dict | None:
    """The first result of `plant` (and `task`, when given), or None."""
    return next((r for r in results if r["spec"].plant == plant
                 and task in (None, r["spec"].task)), None)


def finite_or_none(x):
    """float(x), or None when it is not finite (JSON has no nan)."""
    x = float(x)
    return x if np.isfinite(x) else None


def summarize(m: ro.Metrics) -> dict:
    """Table row of one run: worst joint for the errors and the overshoot,
    mean over joints for the RMS current and RMS du."""
    return {
        "rms_error": float(np.max(m.rms_error)),
        "max_error": float(np.max(m.max_error)),
        "overshoot": float(np.max(m.overshoot)),
        "settling_time": float(m.settling_time),
        "rms_current": float(np.mean(m.rms_current)),
        "rms_du": float(np.mean(m.rms_du)),
        "min_tension": finite_or_none(m.min_tension),  # None for the pendulum (no cables)
        "diverged": bool(m.diverged),
        "sse": float(m.sse),
    }


def gravity_error_fit(traces: ro.Traces, velocity_steps, step_duration: float,
                      steady_after: float) -> dict:
    """The pendulum's gravity-driven error: a least-squares fit of the speed
    error over the steady part of every step (t - t_step >= steady_after),
        e(t) = a sin(theta) + b cos(theta) + c_j   (c_j: one offset per step),
    returning the amplitude hypot(a, b) [rad/s], the steady RMS error and the
    residual RMS after the fit. NaN when fewer than 20 steady samples exist.
    """
    t = np.asarray(traces.t, np.float64)
    err = np.asarray(traces.y[:, 0] - traces.ref[:, 0], np.float64)
    theta = np.asarray(traces.q_meas[:, 0], np.float64)
    n_steps = len(np.atleast_1d(velocity_steps))
    idx = np.clip(np.floor(t / step_duration + 1e-9).astype(int), 0, n_steps - 1)
    since = t - idx * step_duration
    mask = since >= steady_after - 1e-9
    nan = {"amplitude": float("nan"), "steady_rms": float("nan"), "residual_rms": float("nan"),
           "samples": int(mask.sum())}
    if mask.sum() < 20:
        return nan
    steps = np.unique(idx[mask])
    X = np.column_stack([np.sin(theta[mask]), np.cos(theta[mask])]
                        + [(idx[mask] == j).astype(float) for j in steps])
    coef, *_ = np.linalg.lstsq(X, err[mask], rcond=None)
    resid = err[mask] - X @ coef
    return {"amplitude": float(np.hypot(coef[0], coef[1])),
            "steady_rms": float(np.sqrt(np.mean(err[mask] ** 2))),
            "residual_rms": float(np.sqrt(np.mean(resid**2))), "samples": int(mask.sum())}


def peak_beyond_final(traces: ro.Traces, Ts: float, t_end: float) -> tuple[float, float]:
    """(largest excursion of any joint past its final reference, in the
    direction of the move, at any time [rad]; when [s]) -- unlike
    `Metrics.overshoot`, which counts only after the reference stops."""
    y, ref = np.asarray(traces.y), np.asarray(traces.ref)
    k_end = min(int(round(t_end / Ts)), len(y) - 1)
    final = ref[k_end]
    beyond = (y - final) * np.sign(final - ref[0])
    k, j = np.unravel_index(np.argmax(beyond), beyond.shape)
    return max(float(beyond[k, j]), 0.0), float(np.asarray(traces.t)[k])


def findings(results: list[dict]) -> list[dict]:
    """The paper's three qualitative claims, judged on this run.

    Rules (stated before the run, not tuned to it):
      (1) gravity error: on the pendulum, the PID's fitted sinusoidal error
          amplitude (`gravity_error_fit`) is at least 2x the MPC's and at
          least 2 velocity quanta (2 pi / counts / T_s).
      (2) smoothness: in each experiment, the MPC's RMS du (mean over joints)
          is below the PID's.
      (3) end-of-move overshoot, robot position task: the PID's worst-joint
          overshoot exceeds 2 encoder counts and the MPC's does not ("holds");
          both exceed it but the PID's is at least 3x the MPC's ("partly");
          otherwise "does not hold". N/A when the run ends before the move.
    """
    out = []

    pend = experiment(results, "pendulum")
    if pend is not None:
        s = pend["spec"]
        ref = pend["reference"]
        fits = {c: gravity_error_fit(pend[c].traces, ref.velocity_steps,
                                     float(ref.step_duration), s.steady_after)
                for c in ("mpc", "pid")}
        quantum = 2 * np.pi / s.counts_per_rev / s.Ts
        a_m, a_p = fits["mpc"]["amplitude"], fits["pid"]["amplitude"]
        if not (np.isfinite(a_m) and np.isfinite(a_p)):
            verdict = "n/a (run too short for a steady window)"
        elif a_p >= 2 * a_m and a_p >= 2 * quantum:
            verdict = "holds"
        elif a_p >= 2 * a_m:
            verdict = (f"does not hold (MPC's is {a_p / max(a_m, 1e-30):.3g}x smaller, but the "
                       "PID's is below 2 velocity quanta: no visible sinusoid to remove)")
        else:
            verdict = "does not hold (the MPC's sinusoid is not 2x smaller than the PID's)"
        out.append({
            "finding": "(1) MPC removes the pendulum's gravity-driven sinusoidal error that PID "
                       "leaves",
            "verdict": verdict,
            "numbers": {"amplitude_mpc": a_m, "amplitude_pid": a_p, "velocity_quantum": quantum,
                        "steady_rms_mpc": fits["mpc"]["steady_rms"],
                        "steady_rms_pid": fits["pid"]["steady_rms"],
                        "residual_rms_mpc": fits["mpc"]["residual_rms"],
                        "residual_rms_pid": fits["pid"]["residual_rms"]},
            "text": f"fitted sin(theta) error amplitude: PID {a_p:.4g} rad/s, MPC {a_m:.4g} rad/s "
                    f"(velocity quantum {quantum:.3g} rad/s); steady RMS error PID "
                    f"{fits['pid']['steady_rms']:.4g}, MPC {fits['mpc']['steady_rms']:.4g} rad/s",
        })

    per = {}
    for r in results:
        du_m, du_p = float(np.mean(r["mpc"].rms_du)), float(np.mean(r["pid"].rms_du))
        per[r["spec"].name] = {"rms_du_mpc": du_m, "rms_du_pid": du_p,
                               "pid_over_mpc": du_p / du_m if du_m > 0 else float("inf")}
    holds = [v["rms_du_mpc"] < v["rms_du_pid"] for v in per.values()]
    verdict = ("holds" if all(holds) else "does not hold" if not any(holds) else
               "partly (holds in " + ", ".join(k for k, v in per.items()
                                              if v["rms_du_mpc"] < v["rms_du_pid"]) + " only)")
    out.append({
        "finding": "(2) MPC's control signal is smoother than PID's with quantised encoders",
        "verdict": verdict, "numbers": per,
        "text": "; ".join(f"{k}: RMS du PID {v['rms_du_pid']:.4g} A, MPC {v['rms_du_mpc']:.4g} A"
                          for k, v in per.items()),
    })

    pos = experiment(results, "cable_robot", "position")
    if pos is not None:
        s = pos["spec"]
        o_m, o_p = float(np.max(pos["mpc"].overshoot)), float(np.max(pos["pid"].overshoot))
        thr = 2 * 2 * np.pi / s.counts_per_rev
        t_end = pos["move_end"]
        if pos["duration"] <= t_end:
            verdict = "n/a (run ends before the move does)"
        elif o_p > thr and o_m <= thr:
            verdict = "holds"
        elif o_p > thr and o_p >= 3 * o_m:
            verdict = "partly (both overshoot; PID by far more)"
        elif o_p <= thr:
            verdict = "does not hold (the PID does not overshoot by more than 2 counts)"
        else:
            verdict = ("does not hold (both overshoot, " + ("the MPC more" if o_m > o_p else
                       "the PID less than 3x the MPC") + ")")
        vel = experiment(results, "cable_robot", "velocity")
        extra = ""
        beyond = {c: peak_beyond_final(pos[c].traces, s.Ts, t_end) for c in ("mpc", "pid")}
        numbers = {"overshoot_mpc": o_m, "overshoot_pid": o_p, "threshold": thr,
                   "peak_beyond_final_mpc": beyond["mpc"][0], "time_peak_mpc": beyond["mpc"][1],
                   "peak_beyond_final_pid": beyond["pid"][0], "time_peak_pid": beyond["pid"][1],
                   "settling_mpc": float(pos["mpc"].settling_time),
                   "settling_pid": float(pos["pid"].settling_time)}
        if vel is not None:
            numbers["velocity_overshoot_mpc"] = float(np.max(vel["mpc"].overshoot))
            numbers["velocity_overshoot_pid"] = float(np.max(vel["pid"].overshoot))
            extra = (f"; velocity task (rad/s): PID {numbers['velocity_overshoot_pid']:.4g}, "
                     f"MPC {numbers['velocity_overshoot_mpc']:.4g}")
        out.append({
            "finding": "(3) PID overshoots at the end of the move and MPC does not",
            "verdict": verdict, "numbers": numbers,
            "text": f"position task, worst-joint overshoot: PID {o_p:.4g} rad, MPC {o_m:.4g} rad "
                    f"(2 counts = {thr:.3g} rad); peak beyond the final reference at any time: PID "
                    f"{beyond['pid'][0]:.4g} rad at {beyond['pid'][1]:.3g} s, MPC "
                    f"{beyond['mpc'][0]:.4g} rad at {beyond['mpc'][1]:.3g} s; settling (band "
                    f"{pos['settle_band']:g} rad) PID {numbers['settling_pid']:.3g} s, "
                    f"MPC {numbers['settling_mpc']:.3g} s" + extra,
        })
    return out


__all__ = ["experiment", "findings", "finite_or_none", "gravity_error_fit",
           "peak_beyond_final", "summarize"]
