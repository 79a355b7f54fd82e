"""The project's tuner against standard baselines, at the same loss and the same
number of closed-loop evaluations (issue 12, part A).

For every tuning problem (pendulum velocity PID and MPC, robot position and
velocity PID and MPC; built from the shipped search specs `sweeps/tune_*.toml`, so every method
sees the spec's variants, criterion, ranges, static groups and constraints):

  * tuner:   `jaxmpc.tuning.search.search` (Sobol screening of every static group,
             constrained gradient refinement, local re-screening) at a Budget;
  * grid:    a full factorial grid (cell centres, log scale; integer H_p
             exhaustive where the grid is finer than the integers) per group;
  * random:  i.i.d. log-uniform points, the same share per group;
  * nelder-mead: scipy's Nelder-Mead, multi-start from random points, the same
             initial step (a factor 3, ln 3) in every log-parameter, restarted
             until the group's share is spent; one point per call;
  * cma-es:  the `cmaes` package (bounded to the box, population B, restarted
             from a random mean when it stops); each population one call;
  * optuna:  TPE (multivariate), one study per group, B trials asked per batch
             and evaluated in one call (ask/tell).

The loss is the same for everyone: the spec's objective over its tuning variants
(`jaxmpc.tuning.variant_loss` + `aggregate`), and a point that violates a
constraint (rho > 1 - margin at the operating point on any variant, min cable
tension < floor, divergence) scores +inf. The budget is the tuner's: its
candidate evaluations (screened + local-screened + checked points, each on all
N variants) plus its gradient evaluations (one forward + backward closed loop
per start and step, on all N variants), counted as evaluations. Every baseline
gets that many evaluations, split equally over the static groups (the grid
hands what an exhausted integer group cannot use to the other groups; CMA-ES
may leave up to B - 1 unspent: it only evaluates whole populations). The best
point of every method is re-checked with `jaxmpc.tuning.search.check` (the same
re-evaluation the tuner's result gets): loss, feasibility, and whether the
plant has settled when the loss window ends.

The referee. In float32 the loss of one controller depends on the compiled
shape it is evaluated in: rounding differences between a batched and a single
rollout flip quantised-encoder counts and move the pendulum PID's loss by ~2 %
(2437 in a batch of 16, 2488 alone, 2464 in float64), more than most gaps
between methods. So every method's best point (the tuner's too) is re-checked
once more in float64, and the table ranks by that value; the float32 re-check
and the value the method itself saw are printed beside it.

Differences that remain, stated: the tuner's gradient refinement tunes the PID
per joint (the baselines search the spec's shared gains, its declared space)
and is not bounded by the ranges; a gradient evaluation costs about 2-4x a
forward one in wall time (visible in the wall-time columns).

Batching: grid, random, CMA-ES and Optuna evaluate B candidates (x N variants)
per compiled call (jit of vmap over candidates of vmap over variants);
Nelder-Mead one candidate per call. The rho of each candidate is one more call
(compiled once per group, on the host CPU: eigvals is CPU-only in XLA; about a
millisecond a candidate).
Each (group, K) shape compiles once; "wall+compile" adds to a method's run time
the compile time of every shape it uses (shared shapes are charged to everyone
who uses them).

CPU (default): reduced windows and budgets, stated in the output; --full: the
specs' windows and Budgets (GPU-sized; the baselines' rho runs on the host CPU,
the tuner's `screen_rho` wherever jaxmpc.search puts it).

Run:  python benchmarks/tuning_baselines.py [--problems pendulum_pid,...] [--full]
                                            [--json out.json] [--batch 16]
      python benchmarks/tuning_baselines.py --full --problems robot_velocity_pid \
          --tuner-result sweeps/paper/tuned_pid_robot_velocity.toml --methods cma-es
          # the baselines at the shipped search's own budget, against its gains file
          # (or its `jaxmpc tune --out` folder); --json is rewritten after every method
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import platform
import time
import tomllib
from pathlib import Path

import jax
import numpy as np

from jaxmpc.core.pytree import cast
from jaxmpc.tuning import constraints as cons
from jaxmpc.tuning import search as S
from jaxmpc.tuning import search_run

ROOT = Path(__file__).resolve().parents[1]


def _cpu(duration: float | None, steps: int) -> dict:
    """The CPU overrides: the window (None: the spec's) and a reduced Budget."""
    return dict(duration=duration, budget=dict(n_screen=256, top_k=2, steps=steps,
                                               local_rounds=3))


# problem -> (spec, CPU overrides). The CPU runs keep each spec's criterion,
# variants, ranges, groups and constraints; they shorten the robot's window to a
# 1.0 s move + 0.5 s settle and cut the tuner's Budget (so every method's).
PROBLEMS = {
    "pendulum_pid": ("sweeps/tune_pendulum_velocity.toml", _cpu(None, 10)),
    "pendulum_mpc": ("sweeps/tune_pendulum_velocity_mpc.toml", _cpu(None, 10)),
    "robot_pid": ("sweeps/tune_robot_position.toml", _cpu(1.5, 5)),
    "robot_mpc": ("sweeps/tune_robot_position_mpc.toml", _cpu(1.5, 5)),
    "robot_velocity_pid": ("sweeps/tune_robot_velocity.toml", _cpu(1.5, 5)),
    "robot_velocity_mpc": ("sweeps/tune_robot_velocity_mpc.toml", _cpu(1.5, 5)),
}


# ------------------------------------------------------------------ the shared loss


class Evaluator:
    """The same loss for every method: unit-cube points of one static group ->
    objective (+inf where infeasible), counted and timed per method."""

    def __init__(self, problem: S.Problem, batch: int):
        self.problem = problem
        self.B = batch
        self.dtype = problem.batch.model.mass.dtype
        self.compiled = {}  # (group name, K) -> (screen exe, rho exe)
        self.compile_s = {}  # (group name, K) -> s
        self.method = None
        # rho needs jnp.linalg.eigvals, which XLA implements on the CPU only: its call
        # runs on the host CPU whatever the rollouts run on.
        self.cpu = jax.devices("cpu")[0]
        self.cpu_batch = jax.device_put(problem.batch, self.cpu)
        self.stats = {}

    # -- parameter mapping
    def names(self, group) -> tuple:
        return S.active_params(self.problem, group)

    def ranges(self, group) -> list[S.Range]:
        cfg = self.problem.group_cfg(group)
        out = []
        for n in self.names(group):
            r = self.problem.space[n]
            if n == "hp" and S.hp_is_integer(cfg) and not r.integer:
                r = S.Range(r.lo, r.hi, r.log, True)
            out.append(r)
        return out

    def params(self, group, U: np.ndarray) -> dict:
        U = np.clip(np.atleast_2d(np.asarray(U, np.float64)), 0.0, 1.0)
        return {n: r.from_unit(U[:, i]) for i, (n, r) in enumerate(zip(self.names(group),
                                                                       self.ranges(group)))}

    # -- compiled calls
    def _exe(self, group, K):
        key = (S.group_name(group), K)
        if key in self.compiled:
            return self.compiled[key]
        p = self.problem
        names = tuple(sorted(self.names(group)))
        fixed = tuple(sorted((k, float(v)) for k, v in p.fixed.items() if k not in names))
        dummy = {n: jax.numpy.ones((K,), self.dtype) for n in names}
        cfg = p.group_cfg(group).replace(checkpoint=False)
        t0 = time.perf_counter()
        f = S.screen_fn(cfg, p.loss, p.objective, names, fixed).lower(dummy, p.batch).compile()
        self.compile_s[key] = time.perf_counter() - t0
        # rho: one compiled K = 1 call per group, looped over the candidates (its run
        # costs about a millisecond; its compile, a minute on the robot, is paid once).
        rkey = (S.group_name(group), "rho")
        if rkey not in self.compiled:
            rcfg = p.group_cfg(group).replace(quantize=False, checkpoint=False)
            one = {n: jax.numpy.ones((1,), self.dtype) for n in names}
            t0 = time.perf_counter()
            self.compiled[rkey] = S.rho_fn(rcfg, names, fixed).lower(
                jax.device_put(one, self.cpu), self.cpu_batch).compile()
            self.compile_s[rkey] = time.perf_counter() - t0
        self.compiled[key] = (f, self.compiled[rkey])
        return self.compiled[key]

    def __call__(self, group, U) -> np.ndarray:
        """Objective of every row of U (K, d) (unit cube), +inf where infeasible.
        Calls are padded to K = 1 (one row) or multiples of B (more rows)."""
        U = np.atleast_2d(np.asarray(U, np.float64))
        n = U.shape[0]
        K = 1 if n == 1 else self.B
        st = self.stats.setdefault(self.method, dict(evaluations=0, shapes=set(),
                                                     compile_s=0.0, best=np.inf, where=None))
        f, r = self._exe(group, K)
        st["shapes"].update({(S.group_name(group), K), (S.group_name(group), "rho")})
        out = np.empty(n)
        pv = self.params(group, U)
        for s in range(0, n, K):
            idx = np.arange(s, s + K).clip(max=n - 1)
            arr = {k: jax.numpy.asarray(v[idx], self.dtype) for k, v in sorted(pv.items())}
            pv_cpu = jax.device_put(arr, self.cpu)
            res = {k: np.asarray(v) for k, v in f(arr, self.problem.batch).items()}
            rho = np.array([float(np.asarray(r({k: v[j:j + 1] for k, v in pv_cpu.items()},
                                                 self.cpu_batch))[0])
                            for j in range(min(K, n - s))] + [np.inf] * (K - min(K, n - s)))
            feas = cons.feasible(self.problem.constraints, rho, np.min(res["min_tension"], 1),
                                 np.any(res["diverged"], 1))
            obj = np.where(feas, res["objective"].astype(np.float64), np.inf)
            m = min(K, n - s)
            out[s:s + m] = obj[:m]
        st["evaluations"] += n
        i = int(np.argmin(out))
        if out[i] < st["best"]:
            st["best"] = float(out[i])
            st["where"] = (group, {k: float(v[i]) for k, v in pv.items()})
        return out


# ------------------------------------------------------------------ budgets


def split(total: int, groups: list) -> list[int]:
    G = len(groups)
    return [total // G + (1 if g < total % G else 0) for g in range(G)]


def grid_points(ev: Evaluator, group, n: int) -> np.ndarray:
    """A full factorial grid of at most n points, as balanced as the dimensions
    allow (integer dimensions capped at their number of integers)."""
    rs = ev.ranges(group)
    d = len(rs)
    cap = [int(r.hi - r.lo + 1) if r.integer else 10**9 for r in rs]
    m = [min(c, max(1, int(math.floor(n ** (1 / d) + 1e-9)))) for c in cap]
    grew = True
    while grew:  # add a level to the coarsest dimension while the product fits
        grew = False
        for i in sorted(range(d), key=lambda i: m[i]):
            if m[i] < cap[i] and math.prod(m) // m[i] * (m[i] + 1) <= n:
                m[i] += 1
                grew = True
                break
    axes = []
    for r, k in zip(rs, m):
        if r.integer and k >= r.hi - r.lo + 1:
            u = r.to_unit(np.arange(r.lo, r.hi + 1))  # exhaustive: the integers
        else:
            u = (np.arange(k) + 0.5) / k
            if r.integer:  # distinct integers only
                u = u[np.unique(r.from_unit(u), return_index=True)[1]]
        axes.append(np.asarray(u, np.float64))
    mesh = np.meshgrid(*axes, indexing="ij")
    return np.stack([x.ravel() for x in mesh], 1)


# ------------------------------------------------------------------ methods


def run_grid(ev, groups, total, seed):
    shares = split(total, groups)
    pts = []
    left = 0
    # Groups in increasing capacity: what an exhausted group cannot use goes on.
    order = sorted(range(len(groups)), key=lambda g: len(grid_points(ev, groups[g], 10**7)))
    for j, g in enumerate(order):
        n = shares[g] + left
        P = grid_points(ev, groups[g], n)
        left = n - len(P)
        pts.append((groups[g], P))
    for g, P in pts:
        ev(g, P)


def run_random(ev, groups, total, seed):
    rng = np.random.default_rng(seed)
    for g, n in zip(groups, split(total, groups)):
        ev(g, rng.random((n, len(ev.names(g)))))


def run_nelder_mead(ev, groups, total, seed, step=math.log(3.0)):
    import scipy.optimize

    rng = np.random.default_rng(seed + 1)
    for g, n in zip(groups, split(total, groups)):
        rs = ev.ranges(g)
        d = len(rs)
        width = np.array([(math.log(r.hi) - math.log(r.lo)) if r.log else (r.hi - r.lo)
                          for r in rs])
        left = n
        while left > 0:
            x0 = rng.random(d)
            sim = np.vstack([x0] + [x0 + np.eye(d)[i] * step / width[i] *
                                    (1 if x0[i] < 0.5 else -1) for i in range(d)])
            maxfev = min(left, 60 * (d + 1))
            used = [0]

            def f(u):
                if used[0] >= maxfev:
                    raise StopIteration
                used[0] += 1
                return float(ev(g, np.clip(u, 0, 1)[None])[0])

            try:
                scipy.optimize.minimize(f, x0, method="Nelder-Mead",
                                        options=dict(maxfev=maxfev, initial_simplex=sim,
                                                     xatol=1e-3, fatol=0.0))
            except StopIteration:
                pass
            left -= used[0]


def run_cma(ev, groups, total, seed):
    import cmaes

    rng = np.random.default_rng(seed + 2)
    for g, n in zip(groups, split(total, groups)):
        d = len(ev.names(g))
        left = n
        restart = 0
        while left >= ev.B:
            opt = cmaes.CMA(mean=rng.random(d), sigma=0.3, bounds=np.array([[0.0, 1.0]] * d),
                            population_size=ev.B, seed=seed + 100 * restart)
            restart += 1
            while left >= ev.B and not opt.should_stop():
                X = np.stack([opt.ask() for _ in range(ev.B)])
                y = ev(g, X)
                left -= ev.B
                # cmaes needs finite values: infeasible points rank last.
                y = np.where(np.isfinite(y), y, 1e30)
                opt.tell(list(zip(X, y)))


def run_optuna(ev, groups, total, seed):
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    for gi, (g, n) in enumerate(zip(groups, split(total, groups))):
        names = ev.names(g)
        sampler = optuna.samplers.TPESampler(seed=seed + gi, multivariate=True,
                                             n_startup_trials=min(32, max(n // 8, 4)))
        study = optuna.create_study(sampler=sampler)
        left = n
        while left > 0:
            k = min(ev.B, left) if left >= ev.B else left
            trials = [study.ask() for _ in range(k)]
            U = np.array([[t.suggest_float(nm, 0.0, 1.0) for nm in names] for t in trials])
            y = ev(g, U) if k > 1 else ev(g, U[:1])
            for t, v in zip(trials, y):
                study.tell(t, float(v) if np.isfinite(v) else 1e30)
            left -= k


METHODS = {"grid": run_grid, "random": run_random, "nelder-mead": run_nelder_mead,
           "cma-es": run_cma, "optuna-tpe": run_optuna}


# ------------------------------------------------------------------ driver


def build(name: str, full: bool, local: str | None = None):
    spec_path, cpu = PROBLEMS[name]
    s = search_run.load_search_spec(ROOT / spec_path)
    budget = s["budget"]
    if local is not None:  # the tuner's local search (Budget.local)
        budget = dataclasses.replace(budget, local=local)
    dur = None
    if not full:
        budget = dataclasses.replace(budget, **cpu["budget"])
        dur = cpu["duration"]
    problem, _ = search_run.build_problem(s)
    if dur is not None:
        problem = dataclasses.replace(problem, cfg=problem.cfg.replace(duration=dur))
    return spec_path, s, problem, budget


def _tuner_row(b: dict, N: int, **row) -> dict:
    """The tuner's row; b: its SearchResult.budget (rollouts and gradient evaluations
    on all N variants, wall times)."""
    return dict(method="tuner (jaxmpc.tuning.search)",
                evaluations=(b["rollouts"] + b["gradient_evaluations"]) // N,
                eval_detail=f"{b['rollouts'] // N} forward + {b['gradient_evaluations'] // N} "
                            f"gradient", wall_s=b["wall_s_without_compile"], **row)


def tuner_row_from_run(source: Path, s: dict, problem: S.Problem) -> dict:
    """The tuner's row from a finished search of this very spec, so that a baseline at
    the spec's full budget need not rerun it: its result, re-checked here, and its
    budget. `source` is a `jaxmpc tune SPEC --out` folder (its summary.json) or the
    gains file that search wrote (its [metadata]: spec digest, budget, edges).

    Raises:
      ValueError: no summary or gains file there, or one of another spec's text.
    """
    source = Path(source)
    if source.suffix == ".toml" and source.is_file():
        meta = tomllib.loads(source.read_text())["metadata"]
        digest, budget, loss = meta.get("spec_digest"), meta["budget"], meta["criterion"]["loss"]
        edges = {} if meta["constraints"].get("edges", "none") == "none" else {
            "recorded": meta["constraints"]["edges"]}
        params, group = search_run.candidate_from_file(problem.cfg, source)
    elif (source / "summary.json").is_file():
        run = json.loads((source / "summary.json").read_text())
        digest, budget, loss, edges = (run.get("spec_digest"), run["budget"], run["loss"],
                                       run["edges"])
        group, params = run["best"]["group"], run["best"]["params"]
    else:
        raise ValueError(f"--tuner-result: {source} is neither a gains file nor a "
                         "`jaxmpc tune SPEC --out` folder with a summary.json")
    if digest != s["spec"].digest:
        raise ValueError(f"--tuner-result: {source} is a result of another spec text "
                         f"(digest {digest}, this spec's {s['spec'].digest})")
    ch = S.check(problem, group, params)
    return _tuner_row(budget, problem.n_variants, loss=ch.objective, feasible=ch.feasible,
                      settled=ch.settled, group=S.group_name(group),
                      wall_compile_s=budget["wall_s_total"], params=params,
                      edges=edges, search_loss=loss, source=str(source))


def run_problem(name, full, batch, seed, methods, referee=True, local=None, tuner_result=None,
                json_path=None, budget_scale=1.0):
    """One problem's table (a dict, `format_table`'s input). With `json_path`, the rows
    so far are written there after every method, so an interrupted run keeps them.
    `budget_scale`: each baseline gets this many times the tuner's evaluations (1: the
    same budget, the fair table; more: a harder challenge of the tuner's result)."""
    spec_path, s, problem, budget = build(name, full, local)
    N = problem.n_variants
    groups = list(problem.all_groups())
    print(f"\n== {name}: {spec_path}, window {problem.cfg.duration} s, {N} variants, "
          f"{len(groups)} static groups; tuner Budget {budget}", flush=True)
    if tuner_result is not None:
        row = tuner_row_from_run(tuner_result, s, problem)
        print(f"  tuner (from {tuner_result}): {row['loss']:.6g}, its run saw "
              f"{row['search_loss']:.6g}", flush=True)
    else:
        t0 = time.perf_counter()
        res = S.search(problem, budget, seed=s["seed"], verbose=False)
        row = _tuner_row(res.budget, N, loss=res.check.objective, feasible=res.check.feasible,
                         settled=res.check.settled, group=S.group_name(res.best.group),
                         wall_compile_s=time.perf_counter() - t0, params=res.best.params,
                         edges=res.edges)
        print(f"  tuner: {row['loss']:.6g}", flush=True)
    dtype = str(problem.batch.model.mass.dtype)
    # A float64 criterion is its own referee: each row's re-check by
    # `S.check` is already the float64 score.
    own_referee = referee and dtype == "float64"
    rows, evals = [], int(round(row["evaluations"] * budget_scale))

    def add(row):
        if own_referee:
            row["loss64"], row["feasible64"] = row["loss"], row["feasible"]
        rows.append(row)

    def table(rows, partial=False):
        return dict(problem=name, spec=spec_path, duration=problem.cfg.duration, variants=N,
                    groups=len(groups), dtype=dtype, budget=budget.describe(), rows=rows,
                    budget_scale=budget_scale, **({"partial": True} if partial else {}))
    add(row)
    print(f"  tuner budget: {row['eval_detail']} evaluations, {row['wall_compile_s']:.0f} s "
          f"with compile; each baseline gets {evals}", flush=True)
    ev = Evaluator(problem, batch)
    for m in methods:
        ev.method = m
        t0 = time.perf_counter()
        c0 = sum(ev.compile_s.values())
        METHODS[m](ev, groups, evals, seed)
        st = ev.stats[m]
        wall = time.perf_counter() - t0 - (sum(ev.compile_s.values()) - c0)
        comp = sum(ev.compile_s[k] for k in st["shapes"])
        row = dict(method=m, evaluations=st["evaluations"], wall_s=wall,
                   wall_compile_s=wall + comp, loss=float("inf"), feasible=False,
                   settled=False, group="-", params=None, edges={})
        if st["where"] is not None:
            g, p = st["where"]
            ch = S.check(problem, g, p)
            edges = {k: e for k, v in p.items() if k in problem.space
                     and (e := problem.space[k].at_edge(v))}
            row.update(loss=ch.objective, feasible=ch.feasible, settled=ch.settled,
                       group=S.group_name(g), params=p, edges=edges, search_loss=st["best"])
        add(row)
        print(f"  {m}: {row['loss']:.6g} ({row['evaluations']} evaluations, {wall:.1f} s + "
              f"{comp:.1f} s compile)", flush=True)
        if json_path:
            Path(json_path).write_text(json.dumps([table(rows, partial=True)], indent=1,
                                                  default=float))
    if referee and not own_referee:
        # The referee: every method's best point re-checked in float64 (same variants,
        # window and constraints). In float32, rounding differences between compiled
        # shapes flip encoder counts and move the loss by ~1-2 % (measured on the
        # pendulum PID: 2437 batched, 2488 single, 2464 in float64), more than the
        # gaps between methods; float64 moves it by ~1e-4 %.
        import jax.numpy as jnp

        jax.config.update("jax_enable_x64", True)
        p64 = dataclasses.replace(problem, batch=cast(problem.batch, jnp.float64))
        for row in rows:
            if row["params"] is None:
                row["loss64"], row["feasible64"] = float("inf"), False
                continue
            g = next(x for x in groups if S.group_name(x) == row["group"]) if row[
                "group"] != "base" else {}
            ch = S.check(p64, g, row["params"])
            row["loss64"], row["feasible64"] = ch.objective, ch.feasible
            print(f"  float64 re-check {row['method']}: {ch.objective:.6g} "
                  f"(feasible {ch.feasible})", flush=True)
    return table(rows)


def format_table(out: dict) -> str:
    dtype = out.get("dtype", "float32")
    # A float64 criterion is its own referee: one re-check column, not two equal ones.
    own = "" if dtype == "float64" else f" loss, {dtype} re-check |"
    lines = [f"{out['problem']} ({out['spec']}, window {out['duration']} s, {out['variants']} "
             f"variants, {out['groups']} groups)",
             f"| method | loss, float64 re-check |{own} loss seen by the method | feasible | "
             "settled | evaluations | wall [s] | wall+compile [s] | group | at range edge |",
             "|---|" + "---|" * (9 + bool(own))]
    ref = all("loss64" in r for r in out["rows"])
    key = "loss64" if ref else "loss"
    best = min(r[key] for r in out["rows"])
    for r in out["rows"]:
        mark = " **(best)**" if r[key] == best else ""
        seen = r.get("search_loss")
        l64 = (f"{r['loss64']:.5g}" + ("" if r["feasible64"] else " (infeasible)")) if ref else "-"
        recheck = "" if not own else f" {r['loss']:.5g}{'' if ref else mark} |"
        lines.append(f"| {r['method']} | {l64}{mark if ref else ''} |{recheck} "
                     f"{'-' if seen is None else f'{seen:.5g}'} | {r['feasible']} | "
                     f"{r['settled']} | {r['evaluations']} | {r['wall_s']:.1f} | "
                     f"{r['wall_compile_s']:.1f} | {r['group']} | "
                     f"{', '.join(f'{k}:{v}' for k, v in r['edges'].items()) or '-'} |")
    tuner = out["rows"][0][key]
    beaten = [r["method"] for r in out["rows"][1:] if r[key] < tuner]
    scale = out.get("budget_scale", 1.0)
    at = "" if scale == 1.0 else f", baselines at {scale:g}x the tuner's budget"
    lines.append(f"verdict ({'float64' if ref else 'float32'} re-check{at}): " + (
        "the tuner is at least as good as every baseline" if not beaten
        else f"BEATEN by {', '.join(beaten)}"))
    gaps = [abs(r["loss"] - r["search_loss"]) / max(abs(r["loss"]), 1e-300)
            for r in out["rows"][1:] if r.get("search_loss") not in (None, float("inf"))
            and math.isfinite(r["loss"])]
    if gaps:
        lines.append(f"re-check vs seen loss: up to {100 * max(gaps):.2g} % apart (rounding "
                     f"through the quantised encoders: differences below this are noise)")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--problems", default=",".join(PROBLEMS),
                    help=f"comma-separated, from {list(PROBLEMS)}")
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--full", action="store_true",
                    help="the specs' windows and Budgets (GPU-sized)")
    ap.add_argument("--batch", type=int, default=16,
                    help="candidates per compiled call (CMA-ES population, TPE batch)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None)
    ap.add_argument("--budget-scale", type=float, default=1.0,
                    help="each baseline gets this many times the tuner's evaluations (default "
                         "1, the same budget; more: a harder challenge of the tuner's result)")
    ap.add_argument("--no-referee", dest="referee", action="store_false",
                    help="skip the float64 re-check of every method's best point")
    ap.add_argument("--local", default=None, choices=S.LOCAL_SEARCHES,
                    help="the tuner's local search (Budget.local; default: the spec's)")
    ap.add_argument("--tuner-result", default=None, metavar="FOLDER_OR_GAINS",
                    help="with --full and one problem: take the tuner's result and budget "
                         "from this `jaxmpc tune` output folder, or the gains file it wrote, "
                         "of the same spec instead of searching again")
    args = ap.parse_args(argv)
    # Names are checked before anything compiles (a typo used to surface after the
    # tuner's re-check, minutes in).
    for flag, given, known in (("--problems", args.problems, PROBLEMS),
                               ("--methods", args.methods, METHODS)):
        unknown = [n for n in given.split(",") if n not in known]
        if unknown:
            ap.error(f"{flag}: unknown {unknown}; expected some of {list(known)}")
    if not (args.budget_scale > 0 and math.isfinite(args.budget_scale)):
        ap.error(f"--budget-scale: got {args.budget_scale}; expected a finite number > 0")
    if args.tuner_result and not (args.full and "," not in args.problems and not args.local):
        ap.error("--tuner-result: needs --full and one problem, without --local (it is the "
                 "spec's own search at the spec's budget)")
    print(f"jax {jax.__version__} on {jax.default_backend()} ({platform.machine()}, "
          f"{jax.device_count()} device(s)); {'full' if args.full else 'CPU-reduced'} budgets")
    names = args.problems.split(",")
    if len(names) > 1:
        # One process per problem: the float64 referee turns on jax_enable_x64, which
        # must not leak into the next problem's float32 runs.
        import subprocess
        import sys
        import tempfile

        outs = []
        for name in names:
            with tempfile.NamedTemporaryFile(suffix=".json") as tmp:
                cmd = [sys.executable, __file__, "--problems", name, "--json", tmp.name,
                       "--batch", str(args.batch), "--seed", str(args.seed),
                       "--methods", args.methods, "--budget-scale", str(args.budget_scale)
                       ] + (["--full"] if args.full else []) + (
                       [] if args.referee else ["--no-referee"]) + (
                       ["--local", args.local] if args.local else [])
                subprocess.run(cmd, check=True)
                outs += json.loads(Path(tmp.name).read_text())
            if args.json:
                Path(args.json).write_text(json.dumps(outs, indent=1, default=str))
        print("\n\n".join(format_table(o) for o in outs))
        return 0
    out = run_problem(names[0], args.full, args.batch, args.seed, args.methods.split(","),
                      args.referee, args.local, args.tuner_result, args.json,
                      args.budget_scale)
    print("\n" + format_table(out), flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps([out], indent=1, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
