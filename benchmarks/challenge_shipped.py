"""Searches against the shipped tuned gains, as an outside reviewer would run them
(issue 12: "they must not find better gains on your criterion").

For each shipped tuning problem (`sweeps/tune_*.toml`, its full window, variants,
criterion and constraints) this starts derivative-free searches AT the shipped
file's point, in the spec's declared space (shared gains; the log scale of its
ranges), and reports whether any finds a feasible point that scores better:

  * local CMA-ES (`cmaes`): mean = the shipped point (per-joint gains: their
    geometric mean), sigma `--sigma` of the unit box, population 16, `--evals`
    evaluations; for a one-parameter group (an MPC's H_p) a dense local grid
    instead (every integer H_p within +-8, or 64 real H_p within +-1);
  * the shipped group's neighbours: the same local search in every other
    static group of the spec, from the same point (a different derivative or
    anti-windup mode, d-estimator, ...).

The loss is the benchmark's `Evaluator` (tuning_baselines.py): the spec's
objective over its variants, +inf where a constraint fails. The shipped point
and every search's best are re-checked in float64 (the referee: float32 losses
move ~1 % between compiled shapes), and the verdict uses those values.

Run:  python benchmarks/challenge_shipped.py [--problems robot_velocity_pid,...]
                                             [--evals 256] [--sigma 0.05] [--json out.json]
                                             [--only-shipped-group]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from tuning_baselines import Evaluator  # noqa: E402

from jaxmpc.core.pytree import cast  # noqa: E402
from jaxmpc.tuning import search as S  # noqa: E402
from jaxmpc.tuning import search_run  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SPECS = {
    "pendulum_pid": "sweeps/tune_pendulum_velocity.toml",
    "pendulum_mpc": "sweeps/tune_pendulum_velocity_mpc.toml",
    "robot_position_pid": "sweeps/tune_robot_position.toml",
    "robot_position_mpc": "sweeps/tune_robot_position_mpc.toml",
    "robot_velocity_pid": "sweeps/tune_robot_velocity.toml",
    "robot_velocity_mpc": "sweeps/tune_robot_velocity_mpc.toml",
}


def shipped_point(s: dict, problem: S.Problem, path: Path | None = None
                  ) -> tuple[dict, dict, Path]:
    """(params as `search` names them, static group, path) of the spec's installed file,
    or of the gains file at `path`."""
    path = ROOT / "sweeps" / s["spec"]["tune"]["install"] if path is None else Path(path)
    params, group = search_run.candidate_from_file(problem.cfg, path)
    return params, group, path


def to_unit(ev: Evaluator, group: dict, params: dict) -> np.ndarray:
    """The point in the group's unit box (per-joint values: their geometric mean)."""
    u = []
    for n, r in zip(ev.names(group), ev.ranges(group)):
        v = np.asarray(params.get(n, r.lo), np.float64).ravel()
        v = float(np.exp(np.mean(np.log(np.maximum(v, r.lo))))) if r.log else float(np.mean(v))
        u.append(float(np.clip(r.to_unit(v), 0.0, 1.0)))
    return np.array(u)


def local_search(ev: Evaluator, group: dict, u0: np.ndarray, evals: int, sigma: float,
                 seed: int) -> None:
    """Spends `evals` evaluations near u0 (the Evaluator records the best)."""
    names, ranges = ev.names(group), ev.ranges(group)
    if len(names) == 1:
        r = ranges[0]
        x0 = float(r.from_unit(np.array([u0[0]]))[0])
        vals = (np.arange(max(r.lo, round(x0) - 8), min(r.hi, round(x0) + 8) + 1) if r.integer
                else np.linspace(max(r.lo, x0 - 1), min(r.hi, x0 + 1), 64))
        ev(group, r.to_unit(vals)[:, None])
        return
    import cmaes

    opt = cmaes.CMA(mean=u0, sigma=sigma, bounds=np.array([[0.0, 1.0]] * len(u0)),
                    population_size=ev.B, seed=seed)
    left = evals
    while left >= ev.B and not opt.should_stop():
        X = np.stack([opt.ask() for _ in range(ev.B)])
        y = ev(group, X)
        left -= ev.B
        opt.tell(list(zip(X, np.where(np.isfinite(y), y, 1e30))))


def challenge(name: str, evals: int, sigma: float, seed: int, batch: int,
              only_shipped: bool = False) -> dict:
    spec_path = ROOT / SPECS[name]
    s = search_run.load_search_spec(spec_path)
    problem, _ = search_run.build_problem(s)
    params0, group0, path = shipped_point(s, problem)
    groups = list(problem.all_groups())
    key0 = S.group_name({k: v for k, v in group0.items()
                         if k in {k2 for g in groups for k2 in g}})
    print(f"\n== {name}: {SPECS[name]}, shipped {path.name} ({key0}), {len(groups)} groups, "
          f"{evals} evaluations per group", flush=True)
    ev = Evaluator(problem, batch)
    t0 = time.perf_counter()
    rows = []
    for g in groups:
        if only_shipped and S.group_name(g) != key0:
            continue
        ev.method = S.group_name(g)
        local_search(ev, g, to_unit(ev, g, params0), evals, sigma, seed)
        st = ev.stats[ev.method]
        rows.append(dict(group=ev.method, evaluations=st["evaluations"], best32=st["best"],
                         where=st["where"]))
        print(f"  {ev.method}: best {st['best']:.6g} ({st['evaluations']} evaluations)",
              flush=True)
    wall = time.perf_counter() - t0
    # The referee: float64 re-checks of the shipped point and of every group's best.
    jax.config.update("jax_enable_x64", True)
    p64 = dataclasses.replace(problem, batch=cast(problem.batch, jax.numpy.float64))
    g0 = next(g for g in groups if S.group_name(g) == key0)
    ship = S.check(p64, g0, params0)
    print(f"  float64: shipped {ship.objective:.6g} (feasible {ship.feasible})", flush=True)
    for row in rows:
        if row["where"] is None:
            row.update(loss64=float("inf"), feasible64=False, params=None)
            continue
        g, p = row["where"]
        ch = S.check(p64, g, p)
        row.update(loss64=ch.objective, feasible64=ch.feasible, settled=ch.settled, params=p)
        print(f"  float64: {row['group']} best {ch.objective:.6g} (feasible {ch.feasible})",
              flush=True)
        del row["where"]
    better = [r for r in rows if r["feasible64"] and r["loss64"] < ship.objective]
    return dict(problem=name, spec=SPECS[name], shipped=str(path.relative_to(ROOT)),
                shipped_group=key0, shipped_loss64=ship.objective,
                shipped_feasible64=ship.feasible, rows=rows, wall_s=wall,
                beaten=bool(better),
                best_found64=min((r["loss64"] for r in rows), default=float("inf")))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--problems", default=",".join(SPECS))
    ap.add_argument("--evals", type=int, default=256, help="evaluations per static group")
    ap.add_argument("--sigma", type=float, default=0.05, help="CMA-ES step, unit-box units")
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None)
    ap.add_argument("--only-shipped-group", action="store_true",
                    help="search the shipped file's static group only (each robot group "
                         "compiles for minutes on a CPU)")
    a = ap.parse_args(argv)
    out = []
    for name in a.problems.split(","):
        if name not in SPECS:
            raise SystemExit(f"--problems: unknown {name!r}; expected one of {', '.join(SPECS)}")
        out.append(challenge(name, a.evals, a.sigma, a.seed, a.batch, a.only_shipped_group))
    print("\n| problem | shipped (float64) | best local search (float64) | beaten | wall [s] |")
    print("|---|---|---|---|---|")
    for o in out:
        print(f"| {o['problem']} | {o['shipped_loss64']:.6g} | {o['best_found64']:.6g} | "
              f"{'**yes**' if o['beaten'] else 'no'} | {o['wall_s']:.0f} |")
    print(f"\n{jax.devices()[0].platform}, jax {jax.__version__}, "
          f"{time.strftime('%Y-%m-%d %H:%M')}")
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1, default=str))


if __name__ == "__main__":
    main()
