"""Gradient tuning (optax) against derivative-free tuning, on the same loss.

The robot's 6-joint position PID, 18 gains (kp, ki, kd per joint), in log
space for every method, from the same starting gains (`STARTING_GAINS`), on
the same objective: the mean over payload variants (0, 0.1, 0.2, 0.3 kg) of
the paper's criterion, Metrics.sse (with the divergence penalty of
`jaxmpc.tuning`). float32, quantised encoders. In one process:

  * gradient: `jaxmpc.tuning.tune`, Adam (lr 0.3 in log-gain units; 0.1 is
    reported too) with clip_by_global_norm(1) and the divergence guard, one
    start;
  * Nelder-Mead: scipy.optimize.minimize(method="Nelder-Mead", adaptive=True)
    on the jitted forward objective, stopped at a wall-clock budget;
  * random search: uniform log-gains within a factor 10 of the start, one
    sequential evaluation at a time (the same compiled objective), with the
    same wall-clock budget as Nelder-Mead.

The rollout is kept short so that the benchmark fits in ~5 minutes on two CPU
cores: a 0.15 m vertical quintic in 0.35 s (peak 0.8 m/s, 7 m/s^2, below g so
the cables could stay taut), simulated for 0.5 s (250 steps). Wall times
exclude compilation, which is reported separately (the gradient's compile is
the largest single cost).

Run:  python benchmarks/tune_vs_derivative_free.py [--budget 45] [--steps 40]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np
import scipy.optimize

from jaxmpc import cable_robot, rollout as R, tuning


class _Budget(Exception):
    pass


def _time_to(times, best, target):
    hit = np.nonzero(np.asarray(best) <= target)[0]
    return float(times[hit[0]]) if hit.size else float("nan")


def _best_at(times, best, t):
    idx = np.nonzero(np.asarray(times) <= t)[0]
    return float(best[idx[-1]]) if idx.size else float("nan")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--budget", type=float, default=45.0,
                    help="wall-clock budget of Nelder-Mead and of random search [s]")
    ap.add_argument("--steps", type=int, default=40, help="gradient steps")
    ap.add_argument("--lr", type=float, default=0.3, help="Adam's learning rate (log-gain units)")
    ap.add_argument("--extra-lr", type=float, nargs="*", default=[0.1],
                    help="also report gradient runs at these learning rates (no recompile: "
                         "the learning rate is data in the optax state)")
    ap.add_argument("--duration", type=float, default=0.5, help="simulated time [s]")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None, help="write the results here")
    args = ap.parse_args(argv)
    t_all = time.perf_counter()

    cfg = R.LoopConfig(plant="cable_robot", task="position", controller="pid",
                       duration=args.duration)
    traj = cable_robot.default_trajectory()
    traj = dataclasses.replace(traj, end=traj.start + jnp.asarray([0.0, 0.0, 0.15]),
                               duration=jnp.asarray(0.35, traj.duration.dtype))
    base = R.default_scenario(cfg)._replace(reference=traj)
    batch, _ = tuning.make_variants(cfg, payloads=[0.0, 0.1, 0.2, 0.3], base=base)
    names = ("kp", "ki", "kd")
    layout = tuning.Layout(names, True, cfg.n_joints)
    setup = tuning.Setup(cfg.replace(checkpoint=True), layout, tuning.LossWeights(),
                          tuning.Objective(), tuning.OptimizerSpec())
    theta0 = tuning.initial_parameters(layout, base.pid, 1.0, cfg.Ts)
    x0, unravel = jax.flatten_util.ravel_pytree(theta0)
    x0 = np.asarray(x0, np.float64)
    print(f"robot position PID, {x0.size} log-gains, {cfg.n_steps} steps, 4 payload variants, "
          f"float32; budget {args.budget:g} s for Nelder-Mead and random search")

    # --- the shared forward objective (Nelder-Mead and random search)
    fwd = jax.jit(lambda x: tuning.objective_value(setup, unravel(x), batch, base.pid,
                                                   base.mpc.Hp))
    t = time.perf_counter()
    f0 = float(fwd(jnp.asarray(x0, jnp.float32)))
    fwd_compile = time.perf_counter() - t
    print(f"forward objective compiled in {fwd_compile:.1f} s; starting loss {f0:.6g}")

    def traced(budget):
        rec = dict(t=[], best=[], n=0)
        t0 = time.perf_counter()
        best = [np.inf]

        def f(x):
            if time.perf_counter() - t0 > budget:
                raise _Budget
            v = float(fwd(jnp.asarray(x, jnp.float32)))
            v = v if np.isfinite(v) else 1e30
            best[0] = min(best[0], v)
            rec["t"].append(time.perf_counter() - t0)
            rec["best"].append(best[0])
            rec["n"] += 1
            return v

        return f, rec

    # --- Nelder-Mead
    f, nm = traced(args.budget)
    try:
        scipy.optimize.minimize(f, x0, method="Nelder-Mead",
                                options=dict(maxfev=10**9, maxiter=10**9, adaptive=True,
                                             xatol=0.0, fatol=0.0))
    except _Budget:
        pass
    nm_wall = nm["t"][-1]
    print(f"Nelder-Mead: {nm['n']} evaluations in {nm_wall:.1f} s, best {nm['best'][-1]:.6g}")

    # --- random search, same wall-clock budget
    f, rs = traced(nm_wall)
    rng = np.random.default_rng(args.seed)
    try:
        while True:
            f(x0 + rng.uniform(-np.log(10.0), np.log(10.0), x0.size))
    except _Budget:
        pass
    rs_wall = rs["t"][-1]
    print(f"random search: {rs['n']} evaluations in {rs_wall:.1f} s, best {rs['best'][-1]:.6g}")

    # --- gradient tuning (the main learning rate first, then the extra ones)
    runs = {}
    for lr in [args.lr] + [x for x in args.extra_lr if x != args.lr]:
        res = tuning.tune(cfg, batch, tunable=names, steps=args.steps, starts=1, seed=args.seed,
                          learning_rate=lr, clip_norm=1.0)
        runs[lr] = res
        print(f"gradient (lr {lr:g}): {args.steps} steps in {res.times[-1]:.1f} s "
              f"(+{res.compile_time:.1f} s compile), best {np.min(res.history):.6g}; "
              f"rejected {int(res.rejected_steps[0])}, skipped {int(res.skipped_steps[0])}")
        assert np.isclose(res.initial_loss, f0, rtol=1e-5), (res.initial_loss, f0)
    res = runs[args.lr]
    g_best = np.minimum.accumulate(res.history[:, 0])
    g_times = res.times

    df_best = min(nm["best"][-1], rs["best"][-1])
    df_wall = nm_wall  # random search used the same budget
    t_hit = _time_to(g_times, g_best, df_best)
    rows = []
    for lr, r in runs.items():
        b = np.minimum.accumulate(r.history[:, 0])
        rows.append(dict(method=f"gradient (adam, lr {lr:g})", evals=f"{args.steps + 1} grads",
                         compile_s=r.compile_time, wall_s=r.times[-1], final_loss=b[-1],
                         t_to_nm=_time_to(r.times, b, nm["best"][-1]),
                         t_to_rs=_time_to(r.times, b, rs["best"][-1])))
    rows += [
        dict(method="Nelder-Mead", evals=f"{nm['n']} fwd", compile_s=fwd_compile, wall_s=nm_wall,
             final_loss=nm["best"][-1], t_to_nm=nm_wall,
             t_to_rs=_time_to(nm["t"], nm["best"], rs["best"][-1])),
        dict(method="random search", evals=f"{rs['n']} fwd", compile_s=0.0, wall_s=rs_wall,
             final_loss=rs["best"][-1], t_to_nm=_time_to(rs["t"], rs["best"], nm["best"][-1]),
             t_to_rs=rs_wall),
    ]
    print()
    print("final loss against wall time (compile excluded; t_to_X = time to reach X's final loss)")
    print(tuning.format_table(rows))
    marks = [m for m in (0.5, 1, 2, 5, 10, 20, 30, 45, 60, 90, 120) if m <= max(df_wall, 1.0)]
    curve = [dict(t_s=m, **{f"gradient_lr{lr:g}": _best_at(r.times, np.minimum.accumulate(
        r.history[:, 0]), m) for lr, r in runs.items()},
                  nelder_mead=_best_at(nm["t"], nm["best"], m),
                  random_search=_best_at(rs["t"], rs["best"], m)) for m in marks]
    print()
    print("best loss so far at wall time t (nan: no evaluation finished yet)")
    print(tuning.format_table(curve))
    ok = np.isfinite(t_hit) and t_hit <= 0.1 * df_wall
    print()
    print(f"goal: gradient (lr {args.lr:g}) reaches the best derivative-free loss {df_best:.6g} within 1/10 of its "
          f"wall time ({0.1 * df_wall:.1f} s): {'MET' if ok else 'NOT MET'} "
          f"(reached at {t_hit:.2f} s)")
    total = time.perf_counter() - t_all
    print(f"total benchmark time {total:.0f} s (JAX {jax.__version__}, "
          f"{jax.devices()[0].platform}, {jax.local_device_count()} device)")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(dict(rows=rows, curve=curve, goal_met=bool(ok), t_hit=t_hit,
                           df_best=df_best, total_s=total,
                           gains={k: np.asarray(v).tolist()
                                  for k, v in res.gains._asdict().items()}), fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
