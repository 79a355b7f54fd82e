"""Running one paper experiment: the MPC, and the PID with tuned gains from a file or
from a grid search on the paper's criterion.

Fairness (paper-notes item 9 and "Start of a run"), all enforced by
`jaxmpc.rollout`: both controllers start at rest in their steady holding state
(PID integrator preloaded with the holding current, MPC with d = 0); the MPC laws
are fed r = theta_ref(t_{k+1}); the PID compares the measurement at t_k with
theta_ref(t_k); the metrics compare the true state at t_k with theta_ref(t_k).
The encoders are quantised (counts from the spec).

MPC settings: `[mpc] gains_file` (a tuned file: H_p, lambda, H_c, reference,
d-estimator) when it exists, else the paper's H_p and the spec's modes.
PID gains: `[pid] gains_file` (relative to the spec) when it exists, read by
`io.gains.read_gains` (its modes included). Otherwise a grid search on the
paper's criterion, the summed squared joint error (`Metrics.sse`): one vmapped
rollout over the Cartesian product of log-spaced kp, ki and kd values (kd also
0), shared by all joints; diverged variants, and robot variants whose minimum
cable tension is negative (a cable would have to push: the rigid-cable plant is
invalid there), are excluded. With `refine = true` a second grid of the same
size spans one coarse step either side of the best point.
"""

from __future__ import annotations

import itertools
import time
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxmpc import pid, variants
from jaxmpc import rollout as ro
from jaxmpc.core.compile import FAST_COMPILE, compile_lowered
from jaxmpc.core.pytree import take
from jaxmpc.io.gains import read_gains
from jaxmpc.io.schema import SpecError
from jaxmpc.reproduce.spec import ExperimentSpec, GridSpec

def compile_jit(fn, *args, fast: bool):
    """`jax.jit(fn)` compiled for `args`; with `fast` on a CPU, with FAST_COMPILE
    (quick mode: the full run and every timing of it use the default options)."""
    return compile_lowered(jax.jit(fn).lower(*args), fast)


def to_numpy(tree):
    """Every leaf of `tree` as a numpy array."""
    return jax.tree_util.tree_map(np.asarray, tree)


def grid_axes(grid: GridSpec, points: int, center: tuple[float, float, float] | None = None
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The (kp, ki, kd) values of one grid stage.

    Coarse stage (center None): `points` log-spaced values over each [lo, hi]
    (kd prefixed by 0 when grid.kd_zero). Refinement: `points` log-spaced
    values spanning one coarse step either side of `center`; a kd centre of 0
    keeps the coarse kd values. Every stage has the same shape, so one
    compiled function serves both.
    """
    axes = []
    for i, b in enumerate((grid.kp, grid.ki, grid.kd)):
        if center is None or center[i] == 0.0 or b[1] == b[0]:
            vals = np.geomspace(b[0], b[1], points)
        else:
            s = (b[1] / b[0]) ** (1.0 / max(points - 1, 1))
            vals = np.geomspace(center[i] / s, center[i] * s, points)
        if i == 2 and grid.kd_zero:
            vals = np.concatenate([[0.0], vals])
        axes.append(vals)
    return tuple(axes)


def loop_config(spec: ExperimentSpec, controller: str, duration: float, **modes) -> ro.LoopConfig:
    """The rollout configuration of `spec` for one controller (traces on); `modes`
    (a gains file's `loop_modes`) override the spec's."""
    spec_modes = dict(disturbance=spec.disturbance, reference=spec.reference,
                      derivative=spec.derivative, anti_windup=spec.anti_windup)
    return ro.LoopConfig(
        plant=spec.plant, task=spec.task, controller=controller, duration=duration, Ts=spec.Ts,
        predictor=spec.predictor, quantize=spec.quantize, settle_band=spec.settle_band,
        traces=True, sensor_noise=float(spec.variant.get("sensor.noise_std", 0.0)) != 0,
        **{**spec_modes, **modes})


def scenario(spec: ExperimentSpec, cfg: ro.LoopConfig, mpc: dict | None = None) -> ro.Scenario:
    """The default plant, model and reference, with the spec's H_p (or the tuned `mpc`
    table's H_p and lambda) and encoder, changed by the spec's [variant] axis values
    (`jaxmpc.variants.apply`)."""
    mpc = mpc or {}
    base = ro.default_scenario(cfg, Hp=mpc.get("Hp", spec.Hp), lam=mpc.get("lam"),
                               counts_per_rev=spec.counts_per_rev, seed=spec.seed)
    if not spec.variant:
        return base
    dtype = base.plant.mass.dtype
    return variants.apply(spec.plant, base, {k: jnp.asarray(v, dtype)
                                             for k, v in spec.variant.items()}, spec.seed)


def _gains_batch(kp, ki, kd, tau_f, kb, n, dtype) -> pid.PIDGains:
    col = lambda x: jnp.asarray(np.repeat(np.asarray(x, np.float64)[:, None], n, 1), dtype)  # noqa: E731
    return pid.PIDGains(col(kp), col(ki), col(kd), col(tau_f), col(kb))


def grid_search(spec: ExperimentSpec, cfg: ro.LoopConfig, base: ro.Scenario, points: int,
                refine: bool, fast: bool, log=print) -> tuple[dict, ro.Metrics, str]:
    """Grid search of shared (kp, ki, kd) on the paper's criterion `Metrics.sse`.

    Returns:
      ({kp, ki, kd, tau_f, kb}: (n,) arrays, the best run's Metrics (numpy,
      with traces), a description of the search).
    """
    n = cfg.n_joints
    dtype = base.model.mass.dtype
    axes_in = ro.Scenario(None, None, None, None, 0, None, None)
    batched = jax.vmap(partial(ro.rollout, cfg), in_axes=(axes_in,))
    compiled = None
    best = None  # (sse, gains tuple, metrics)
    evaluated = diverged = slack_count = 0
    stages = [None] + ([True] if refine and points > 1 else [])
    for stage in stages:
        center = None if stage is None else best[1][:3]
        kp, ki, kd = grid_axes(spec.grid, points, center)
        G = np.array(list(itertools.product(kp, ki, kd)))
        gains = _gains_batch(G[:, 0], G[:, 1], G[:, 2], np.full(len(G), spec.tau_f),
                             np.zeros(len(G)), n, dtype)
        sc = base._replace(pid=gains)
        if compiled is None:
            compiled = compile_jit(batched, sc, fast=fast)
        t0 = time.perf_counter()
        m = to_numpy(compiled(sc))
        slack = m.min_tension < 0  # needs a pushing cable: the rigid-cable plant is invalid
        sse = np.where(m.diverged | slack | ~np.isfinite(m.sse), np.inf, m.sse)
        evaluated += len(G)
        diverged += int(m.diverged.sum())
        slack_count += int((slack & ~m.diverged).sum())
        i = int(np.argmin(sse))
        log(f"   grid stage {'refine' if stage else 'coarse'}: {len(G)} variants in "
            f"{time.perf_counter() - t0:.1f} s, {int(m.diverged.sum())} diverged, "
            f"{int((slack & ~m.diverged).sum())} slack, best sse "
            f"{sse[i]:.4g} at kp={G[i, 0]:.4g} ki={G[i, 1]:.4g} kd={G[i, 2]:.4g}")
        if np.isfinite(sse[i]) and (best is None or sse[i] < best[0]):
            best = (float(sse[i]), tuple(G[i]) + (spec.tau_f,), take(m, i))
    if best is None:
        raise RuntimeError(f"{spec.name}: every PID grid variant diverged or went slack; "
                           "change [grid]")
    kp, ki, kd, tau_f = best[1]
    full = lambda v: np.full(n, float(v))  # noqa: E731
    gains = dict(kp=full(kp), ki=full(ki), kd=full(kd), tau_f=full(tau_f), kb=full(0.0))
    desc = (f"grid search, {len(stages)} stage(s) x {len(G)} variants ({diverged} diverged, "
            f"{slack_count} slack of {evaluated}), shared gains, best sse {best[0]:.4g}")
    return gains, best[2], desc


def _run(cfg: ro.LoopConfig, sc: ro.Scenario, fast: bool) -> ro.Metrics:
    return to_numpy(compile_jit(partial(ro.rollout, cfg), sc, fast=fast)(sc))


def run_experiment(spec: ExperimentSpec, *, quick: bool = False, gains: str = "auto",
                   log=print) -> dict:
    """Runs one experiment under MPC and PID.

    Args:
      spec: the experiment.
      quick: the short smoke version (quick duration and grid, fast compile).
      gains: "auto" (the tuned file when it exists, else the grid search) or
        "grid" (always the grid search).
    Returns:
      {"spec", "duration", "mpc": Metrics, "pid": Metrics (numpy, with
      traces), "gains": {kp, ki, kd, tau_f, kb}, "gains_source": str,
      "pid_modes": {derivative, anti_windup}, "mpc_source": str, "mpc_settings":
      {Hp, lam, Hc, reference, disturbance}, "reference": the scenario's
      reference pytree, "move_end": when it stops moving [s], "settle_band"}.
    """
    duration = spec.quick_duration if quick else spec.duration
    out: dict[str, Any] = {"spec": spec, "duration": duration}

    t0 = time.perf_counter()
    mpc_file = spec.mpc_gains_file
    if gains == "auto" and mpc_file is not None and mpc_file.exists():
        tuned = read_gains(mpc_file, spec.n_joints)
        if not tuned.mpc:
            raise SpecError(spec.source, "mpc.gains_file", repr(str(mpc_file)),
                            "a gains file with an [mpc] table")
        cfg = loop_config(spec, "mpc", duration, **tuned.loop_modes)
        sc = scenario(spec, cfg, tuned.mpc)
        out["mpc_source"] = f"file {mpc_file.name}"
    else:
        cfg = loop_config(spec, "mpc", duration)
        sc = scenario(spec, cfg)
        out["mpc_source"] = "the paper's H_p"
    out["mpc"] = _run(cfg, sc, quick)
    out["mpc_settings"] = {"Hp": float(sc.mpc.Hp), "lam": float(sc.mpc.lam[0, 0]),
                           "Hc": cfg.Hc, "reference": cfg.reference,
                           "disturbance": cfg.disturbance}
    out["reference"] = to_numpy(sc.reference)
    out["move_end"] = float(ro.move_end_time(cfg, sc.reference))
    log(f"   mpc ({out['mpc_source']}: H_p = {float(sc.mpc.Hp):g}, {cfg.reference}) done in "
        f"{time.perf_counter() - t0:.1f} s")

    t0 = time.perf_counter()
    if gains == "auto" and spec.gains_file is not None and spec.gains_file.exists():
        tuned = read_gains(spec.gains_file, spec.n_joints)
        if tuned.pid is None:
            raise SpecError(spec.source, "pid.gains_file", repr(str(spec.gains_file)),
                            "a gains file with a [pid] table")
        cfg = loop_config(spec, "pid", duration, **tuned.loop_modes)
        sc = scenario(spec, cfg)
        sc = sc._replace(pid=tuned.pid_gains(sc.model.mass.dtype))
        out["pid"] = _run(cfg, sc, quick)
        out["gains"] = tuned.pid
        out["gains_source"] = f"file {spec.gains_file.name}"
    else:
        cfg = loop_config(spec, "pid", duration)
        points = spec.quick_grid_points if quick else spec.grid.points
        out["gains"], out["pid"], out["gains_source"] = grid_search(
            spec, cfg, scenario(spec, cfg), points, spec.grid.refine and not quick, fast=quick,
            log=log)
    out["settle_band"] = cfg.band
    out["pid_modes"] = {"derivative": cfg.derivative, "anti_windup": cfg.anti_windup}
    log(f"   pid ({out['gains_source']}) done in {time.perf_counter() - t0:.1f} s")
    return out


__all__ = ["FAST_COMPILE", "compile_jit", "grid_axes", "grid_search", "loop_config",
           "run_experiment", "scenario", "to_numpy"]
