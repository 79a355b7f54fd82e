"""Global screening, then gradient refinement, under constraints (issue 12).

The gradient tuner (`jaxmpc.tuning.tune`) finds a local optimum near its start.
Started from poor gains it stopped in a poor one (the shipped robot position
PID: sse 3.2 where a coarse grid finds 1/800 of it), and it never searched the
static choices (derivative mode, reference mode, ...). `search` first takes
the global picture, then refines:

  1. Screening. For every static group (a combination of LoopConfig choices:
     PID derivative "error"/"measurement" and anti-windup; MPC reference
     "linear"/"preview", disturbance "prediction"/"parallel", H_c), `screen`
     evaluates a scrambled Sobol sample (scipy.stats.qmc, `n_screen` points,
     a power of 2) of the continuous parameters over the declared ranges (log
     scale unless stated; gains shared by all joints) on every tuning
     variant, in ONE compiled call: jit(vmap over candidates of vmap over
     variants of rollout). Its constraint data (divergence, minimum tension)
     come from the same rollouts; `screen_rho` adds the spectral radius at the
     operating point of every screened candidate, again one compiled call
     (vmap of `jaxmpc.constraints.rho_of` over candidates and variants).
  2. Feasibility (`jaxmpc.constraints`): rho <= 1 - margin, min tension >=
     floor, no divergence, on every tuning variant. Infeasible candidates are
     discarded.
  3. Refinement, coarse to fine, in the best `refine_groups` groups. First a
     local search of local_rounds x n_screen candidates (`Budget.local`): Sobol
     screenings in boxes that halve around the best point so far ("box", each
     reusing the screen's compiled call) or CMA-ES generations ("cmaes", from the
     best screened point; "cmaes_starts", several runs from distinct screened
     points and random means, which leave the first basin): they find the best
     of the basin,
     including what the gradient cannot move (an integer H_p under the
     preview or the general law, whose horizon is a mask; lambda) and the
     narrow feasible band where rho nearly binds. Their best `top_k` points go
     to the final check. Then the best `top_k` feasible points of all the
     group's screenings start
     `jaxmpc.tuning.tune` (multi-start; PID per joint from the shared point;
     MPC the real H_p of the closed-form linear law), with the constraints as
     a rejection test in every step.
  4. The result is the best feasible point evaluated anywhere (screen or
     refine), re-checked at the end (`check`): loss, rho, min tension,
     divergence, and whether the loss window ends after the plant has settled.
     A real H_p is rounded and checked against its integer neighbours.

Budget. `Budget` fixes, per static group, the screened candidates; for the
refinement, the starts and gradient steps. Every result records rollouts
(screening evaluations x variants), gradient evaluations, and wall time with
and without compilation.

API (for benchmarks that call it at a given budget of rollouts):
    problem = Problem(cfg, batch, space, groups)      # see `problem_from_spec`
    res = screen(problem, group, candidates)          # -> ScreenResult
    rho = screen_rho(problem, group, candidates)      # -> (K,) worst over variants
    out = search(problem, Budget(...))                # -> SearchResult

Example:
    >>> from jaxmpc import rollout as R, tuning
    >>> from jaxmpc.tuning import search
    >>> cfg = R.LoopConfig(plant="pendulum", task="velocity", controller="pid", duration=2.0)
    >>> batch, _ = tuning.make_variants(cfg)
    >>> prob = search.Problem(cfg, batch, {"kp": search.Range(0.1, 100), "ki": search.Range(1, 1e4)},
    ...                       groups=({"derivative": "measurement"},))
    >>> out = search.search(prob, search.Budget(n_screen=256, top_k=2, steps=10))
    >>> out.best.params, out.best.loss, out.best.rho
"""

from __future__ import annotations

import math
import time
from typing import NamedTuple

import jax
import numpy as np

from jaxmpc import pid
from jaxmpc.tuning.problem import (
    MPC_PARAMS,
    MPC_STATIC,
    PID_PARAMS,
    PID_STATIC,
    LOCAL_SEARCHES,
    Budget,
    Problem,
    Range,
    active_params,
    expand_groups,
    group_name,
    hp_is_integer,
)
from jaxmpc.tuning.screening import (
    END_SPEED_TOL,
    END_TAIL,
    Check,
    ScreenResult,
    apply_params,
    as_arrays,
    check,
    dedupe,
    screen,
    rho_fn,
    screen_fn,
    screen_rho,
    sobol,
)

# ------------------------------------------------------------------ search


class Candidate(NamedTuple):
    """One evaluated controller: group, params ({name: float or (n,) list}),
    objective, rho, min tension (worst variant), where it came from."""

    group: dict
    params: dict
    loss: float
    rho: float
    min_tension: float
    source: str


class SearchResult(NamedTuple):
    """What `search` returns.

    Attributes:
      best: the best feasible Candidate evaluated (screen or refine), re-checked.
      check: the final `Check` of `best`.
      initial: Check of the problem's starting controller (or None).
      groups: per-group summary rows (best screened objective, feasible count, ...).
      screens: {group name: ScreenResult}.
      refined: Candidates found by refinement.
      edges: {param: 'lo'/'hi'} for best params at a range edge (a red flag).
      hp_neighbours: {H_p: objective} of the integer neighbours checked, or None.
      budget: dict: rollouts, gradient evaluations, wall time with and
        without compilation [s].
    """

    best: Candidate
    check: Check
    initial: Check | None
    groups: list
    screens: dict
    refined: list
    edges: dict
    hp_neighbours: dict | None
    budget: dict


def _scalar_params(sr: ScreenResult, i: int) -> dict:
    return {k: float(v[i]) for k, v in sr.params.items()}


def _refine_gradient(problem: Problem, group: dict, starts: list[dict], budget: Budget,
                     dtype) -> tuple[list[Candidate], dict]:
    """tuning.tune multi-start from the screened points (PID per joint; the
    closed-form MPC's real H_p), with the constraints as a rejection test."""
    from jaxmpc.tuning.optimize import tune as _tune

    cfg = problem.group_cfg(group)
    n = cfg.n_joints
    first = jax.tree_util.tree_map(lambda x: x[0], problem.batch)
    if cfg.controller == "pid":
        names = [k for k in ("kp", "ki", "kd", "tau_f", "kb") if k in starts[0]]
        gains_list = []
        for s in starts:
            vals = {**problem.fixed, **s}
            gains_list.append(pid.PIDGains(*(np.full(n, float(vals.get(f, np.asarray(
                getattr(first.pid, f)).ravel()[0]))) for f in pid.PIDGains._fields)))
        base = gains_list[0]
        res = _tune(cfg, problem.batch, tunable=names, per_joint=True, gains=base,
                          loss=problem.loss, objective=problem.objective, optimizer="adam",
                          learning_rate=budget.learning_rate, clip_norm=budget.clip_norm,
                          schedule=budget.schedule, steps=budget.steps,
                          start_gains=gains_list, constraints=problem.constraints,
                          reject_factor=3.0, hp_check=None)
        out = []
        if np.isfinite(res.loss):  # inf: every start was rejected (infeasible) throughout
            params = {f: np.asarray(getattr(res.gains, f), np.float64).tolist() for f in names}
            for k, v in problem.fixed.items():
                params.setdefault(k, v)
            out.append(Candidate(group, params, float(res.loss), float("nan"), float("nan"),
                                 "refine"))
    else:
        # The closed-form linear laws: a real H_p; the rest stays at the screened point.
        hp_starts = [float(s["hp"]) for s in starts]
        fixed = {k: v for k, v in starts[0].items() if k != "hp"}
        batch = jax.vmap(lambda sc: apply_params(cfg, sc, fixed, problem.fixed))(problem.batch)
        res = _tune(cfg, batch, tunable=("hp",), loss=problem.loss,
                          objective=problem.objective, optimizer="adam",
                          learning_rate=budget.learning_rate, clip_norm=budget.clip_norm,
                          schedule=budget.schedule, steps=budget.steps, start_hps=hp_starts,
                          constraints=problem.constraints, reject_factor=3.0, hp_check=None)
        params = {**fixed, "hp": float(res.hp_real)}
        out = [Candidate(group, params, float(res.loss), float("nan"), float("nan"), "refine")
               ] if np.isfinite(res.loss) else []
    n_var = problem.n_variants
    info = dict(gradient_evaluations=int(res.history.size) * n_var,
                refine_wall_s=float(res.times[-1]) if len(res.times) else 0.0,
                refine_compile_s=float(res.compile_time),
                start_values=[float(x) for x in res.history[0]],
                final_values=[float(x) for x in res.final_losses],
                rejected_steps=int(np.sum(res.rejected_steps)),
                infeasible_steps=int(np.sum(res.infeasible_steps)),
                skipped_steps=int(np.sum(res.skipped_steps)))
    return out, info


def _feasible_objective(sr: ScreenResult) -> np.ndarray:
    """(K,) the screened objective, +inf where a candidate breaks a constraint."""
    return np.where(sr.feasible, sr.objective, np.inf)


def pad_candidates(cands: dict, K: int) -> dict:
    """Candidates padded to K rows by repeating the last (so a local round reuses the
    global screen's compiled shape; the repeats are run and counted)."""
    n = len(next(iter(cands.values())))
    idx = np.minimum(np.arange(K), n - 1)
    return {k: np.asarray(v)[idx] for k, v in cands.items()}


def _local_rounds(problem: Problem, group: dict, names: tuple, sr: ScreenResult,
                  budget: Budget, seed: int) -> list[ScreenResult]:
    """Successive local Sobol screenings of every active parameter, each the
    size of the group's global screen (so each reuses its compiled call): round r
    samples a box `local_factor / 2**r` times the range's width (log scale where
    the range is) around the best feasible point found so far in the group. The
    global screen finds the basin; these find the best of it, including what the
    gradient cannot move (lambda, an integer H_p) and the narrow feasible band
    where rho nearly binds. An integer-only group stops once a round has nothing
    new to evaluate."""
    cfg = problem.group_cfg(group)
    K = sr.objective.shape[0]
    def best(x: ScreenResult) -> tuple[float, dict]:
        obj = _feasible_objective(x)
        i = int(np.argmin(obj))
        return float(obj[i]), _scalar_params(x, i)

    (b_obj, centre), out = best(sr), []
    seen = {tuple(np.round([sr.params[k][i] for k in names], 12)) for i in range(K)}
    for r in range(budget.local_rounds):
        factor = budget.local_factor / 2 ** r
        space = {k: problem.space[k].shrink(centre[k], factor) for k in names}
        loc = sobol(space, names, K, seed + 1000 + r, hp_is_integer(cfg))
        loc = dedupe(loc)
        fresh = [i for i in range(len(loc[names[0]]))
                 if tuple(np.round([loc[k][i] for k in names], 12)) not in seen]
        if not fresh:
            break
        loc = pad_candidates({k: v[fresh] for k, v in loc.items()}, K)
        seen |= {tuple(np.round([loc[k][i] for k in names], 12)) for i in range(K)}
        lr = screen(problem, group, loc, rho=True)
        out.append(lr)
        o, c = best(lr)
        if o < b_obj:
            b_obj, centre = o, c
    return out


def _cmaes_rank(problem: Problem, sr: ScreenResult) -> np.ndarray:
    """(K,) finite values for CMA-ES (the `cmaes` package needs them): the objective
    where feasible; above every feasible value where not, ordered by how far a
    candidate breaks its constraints (so a generation with no feasible member
    still moves towards the feasible set)."""
    c = problem.constraints
    rho = np.where(np.isnan(sr.rho), np.inf, sr.rho)
    floor = c.tuning_tension_floor
    worst_t = np.min(sr.min_tension, axis=1)
    worst_t = np.where(np.isnan(worst_t), -np.inf, worst_t)    # a NaN run: the worst breach
    breach = (np.clip(rho - c.rho_max, 0.0, 1.0)
              + np.clip((floor - worst_t) / max(abs(floor), 1e-3), 0.0, 1.0)
              + np.mean(sr.diverged, axis=1))
    return np.where(sr.feasible, sr.objective, 1e30 * (1.0 + breach))


def _rank_last(sr: ScreenResult) -> np.ndarray:
    """The feasible objective, 1e30 where infeasible (`_local_cmaes`'s ranking)."""
    y = _feasible_objective(sr)
    return np.where(np.isfinite(y), y, 1e30)


def _cmaes_run(problem: Problem, group: dict, names: tuple, mean: np.ndarray, sigma: float,
               evals: int, budget: Budget, seed: int, rank) -> tuple[list, float, np.ndarray]:
    """One CMA-ES run (generations of `local_population`, each one `screen` call, rho
    included) in the unit cube of `names`, from `mean` with step `sigma`, until it
    converges or has spent `evals` evaluations (whole generations). CMA-ES is told
    `rank(sr)`, (K,) finite values. Returns (the ScreenResults, the best feasible
    objective, its unit-cube point or None)."""
    import cmaes

    ranges = [problem.space[k] for k in names]
    pop, out, best_obj, best_u = budget.local_population, [], np.inf, None
    opt = cmaes.CMA(mean=mean, sigma=sigma, bounds=np.array([[0.0, 1.0]] * len(names)),
                    population_size=pop, seed=seed)
    while evals >= pop and not opt.should_stop():
        U = np.stack([opt.ask() for _ in range(pop)])
        lr = screen(problem, group, {k: r.from_unit(U[:, j])
                                     for j, (k, r) in enumerate(zip(names, ranges))}, rho=True)
        out.append(lr)
        evals -= pop
        y = _feasible_objective(lr)
        j = int(np.argmin(y))
        if y[j] < best_obj:
            best_obj, best_u = float(y[j]), U[j]
        opt.tell(list(zip(U, rank(lr))))
    return out, best_obj, best_u


def _local_cmaes(problem: Problem, group: dict, names: tuple, sr: ScreenResult,
                 budget: Budget, seed: int) -> list[ScreenResult]:
    """CMA-ES over the unit cube of the group's active parameters (each Range's own
    scale), local_rounds x K evaluations in generations of `local_population`
    (each one `screen` call, rho included), from the best feasible screened point
    with step `local_factor`; when it converges it restarts from the best point
    so far with half the step. Infeasible candidates rank last (cmaes needs finite
    values). The global screen finds the basin; this adapts its steps to the
    basin's shape, which on a rugged quantised loss finds better points than
    shrinking boxes (`_local_rounds`) for the same evaluations. Every restart stays
    in the first basin; `_local_cmaes_starts` leaves it."""
    obj = _feasible_objective(sr)
    if not names or not np.isfinite(obj).any():
        return []
    i = int(np.argmin(obj))
    best_obj = float(obj[i])
    best_u = np.clip([problem.space[k].to_unit(sr.params[k][i]) for k in names], 0.0, 1.0)
    pop, left = budget.local_population, budget.local_rounds * len(obj)
    sigma, restart, out = budget.local_factor, 0, []
    while left >= pop:
        run, o, u = _cmaes_run(problem, group, names, best_u, sigma, left, budget,
                               seed + 2000 + restart, _rank_last)
        if not run:        # converged before its first generation: nothing left to learn
            break
        out += run
        left -= len(run) * pop
        if o < best_obj:
            best_obj, best_u = o, u
        restart, sigma = restart + 1, 0.5 * sigma
    return out


def distinct_starts(U: np.ndarray, order, apart: float) -> list[int]:
    """The rows of U (unit cube) taken in `order` (best first) that differ from every
    earlier kept row by more than `apart` in some coordinate (max-norm)."""
    kept: list[int] = []
    for i in order:
        if all(np.max(np.abs(U[i] - U[j])) > apart for j in kept):
            kept.append(int(i))
    return kept


def _local_cmaes_starts(problem: Problem, group: dict, names: tuple, sr: ScreenResult,
                        budget: Budget, seed: int) -> list[ScreenResult]:
    """Multi-start CMA-ES: `local_starts` runs (`_cmaes_run`) share the local_rounds x K
    evaluations (what a run that converges early leaves goes to the next), each from
    another basin. Up to half of the starts (rounded up) are the group's feasible
    screened points, best first, each more than `local_factor` from the earlier ones
    (max-norm, unit cube), at step `local_factor`; the rest are seeded random means at
    twice the step (no basin in view), since under a thin feasible set the few
    feasible screened points may all lie in one basin. Infeasible candidates rank by
    how far they break the constraints (`_cmaes_rank`), so a run from a random mean
    finds the feasible set.

    Why: under a thin feasible set one start is not enough. The ninth robot position
    search's single start (`_local_cmaes`) stayed in the filter-off basin, where a
    CMA-ES baseline from random means found a 10 % better filtered PID (docs/issue12.md)."""
    obj = _feasible_objective(sr)
    if not names:
        return []
    U = np.clip(np.stack([problem.space[k].to_unit(sr.params[k]) for k in names], axis=1),
                0.0, 1.0)
    order = [i for i in np.argsort(obj, kind="stable") if np.isfinite(obj[i])]
    screened = -(-budget.local_starts // 2)      # at most half: they may share one basin
    starts = [(U[i], budget.local_factor)
              for i in distinct_starts(U, order, budget.local_factor)][:screened]
    rng = np.random.default_rng(seed + 3000)
    starts += [(rng.random(len(names)), 2 * budget.local_factor)
               for _ in range(budget.local_starts - len(starts))]
    pop, left, out = budget.local_population, budget.local_rounds * len(obj), []
    for n, (mean, sigma) in enumerate(starts):
        gens = left // pop
        share = max(gens // (len(starts) - n), min(gens, 1)) * pop
        if not share:
            break
        run, _, _ = _cmaes_run(problem, group, names, mean, sigma, share, budget,
                               seed + 2000 + n, lambda lr: _cmaes_rank(problem, lr))
        out += run
        left -= len(run) * pop
    return out


LOCAL = {"box": _local_rounds, "cmaes": _local_cmaes, "cmaes_starts": _local_cmaes_starts}
"""Budget.local -> the local search of a refined group (the same signature)."""


CHECK_STOP = 1.2
MAX_CHECKS = 6


def search(problem: Problem, budget: Budget = Budget(), *, seed: int = 0,
           initial: dict | None = None, initial_group: dict | None = None,
           verbose: bool = True) -> SearchResult:
    """Screens every static group, refines the best, returns the best feasible
    controller evaluated anywhere (see the module docstring).

    Args:
      problem: the Problem.
      budget: the Budget (equal for the controllers being compared).
      seed: the Sobol scrambling seed (group g uses seed + g).
      initial, initial_group: a baseline controller to report (e.g. the shipped
        gains); it is evaluated and checked, not searched from (the search does
        not depend on it).
    """
    t_all = time.perf_counter()
    dtype = problem.batch.model.mass.dtype
    screens, rows = {}, []
    rollouts = grads = 0
    wall = comp = 0.0
    pool: list[Candidate] = []
    best_so_far = np.inf

    def log(msg):
        if verbose:
            print(msg, flush=True)

    for gi, group in enumerate(problem.all_groups()):
        cfg = problem.group_cfg(group)
        names = active_params(problem, group)
        cands = sobol(problem.space, names, budget.n_screen, seed + gi, hp_is_integer(cfg))
        if hp_is_integer(cfg):
            cands = dedupe(cands)
        sr = screen(problem, group, cands, rho=True if budget.rho_check == "all"
                    else int(budget.rho_check))
        K = sr.objective.shape[0]
        rollouts += K * problem.n_variants
        wall += sr.wall_s
        comp += sr.compile_s
        name = group_name(group)
        screens[name] = sr
        nf = int(np.sum(sr.feasible))
        obj = _feasible_objective(sr)
        ib = int(np.argmin(obj))
        row = dict(group=name, candidates=K, feasible=nf,
                   best_objective=float(obj[ib]) if nf else float("nan"),
                   best_unconstrained=float(np.min(sr.objective)),
                   wall_s=sr.wall_s, compile_s=sr.compile_s)
        if nf:
            pool.append(Candidate(group, _scalar_params(sr, ib), float(sr.objective[ib]),
                                  float(sr.rho[ib]), float(np.min(sr.min_tension[ib])), "screen"))
            best_so_far = min(best_so_far, float(obj[ib]))
            row.update({f"best_{k}": float(v[ib]) for k, v in sr.params.items()})
        rows.append(row)
        log(f"  screen {name}: {K} candidates, {nf} feasible, best {row['best_objective']:.6g} "
            f"(unconstrained {row['best_unconstrained']:.6g}); best objective {best_so_far:.6g}; "
            f"{sr.wall_s:.1f} s + {sr.compile_s:.1f} s compile")

    refined = []
    ranked = sorted([r for r in rows if r["feasible"]], key=lambda r: r["best_objective"])
    refine_info = []
    groups_by_name = {group_name(g): g for g in problem.all_groups()}
    for r in ranked[:budget.refine_groups]:
        group = groups_by_name[r["group"]]
        cfg = problem.group_cfg(group)
        sr = screens[r["group"]]
        order = [i for i in np.argsort(_feasible_objective(sr), kind="stable")
                 if sr.feasible[i]][:budget.top_k]
        starts = [_scalar_params(sr, i) for i in order]
        names = active_params(problem, group)
        if budget.local_rounds:
            rounds = LOCAL[budget.local](problem, group, names, sr, budget, seed)
            for lr in rounds:
                rollouts += lr.objective.shape[0] * problem.n_variants
                wall += lr.wall_s
                comp += lr.compile_s
            lobj = [_feasible_objective(x) for x in rounds]
            # The best top_k local points all go to the final check: the best often sits on
            # a constraint (tension floor, rho), which a re-evaluation in another compiled
            # shape can cross in float32, and then the next best should win, not the screen.
            local = sorted((float(o[i]), ri, i) for ri, o in enumerate(lobj)
                           for i in np.flatnonzero(np.isfinite(o)))
            for _, ri, i in local[:budget.top_k]:
                lr = rounds[ri]
                refined.append(Candidate(group, _scalar_params(lr, i), float(lobj[ri][i]),
                                         float(lr.rho[i]), float(np.min(lr.min_tension[i])),
                                         "local screen"))
            # The gradient starts from the best top_k of all the group's screenings.
            pooled = [(float(o), _scalar_params(x, i)) for x in (sr, *rounds)
                      for i, o in enumerate(_feasible_objective(x))
                      if np.isfinite(o)]
            starts = [p for _, p in sorted(pooled, key=lambda t: t[0])[:budget.top_k]]
            found = f"{min(o.min() for o in lobj):.6g}" if rounds else "nothing new to evaluate"
            log(f"  local {budget.local} {r['group']} ({len(rounds)} calls, "
                f"{sum(x.objective.shape[0] for x in rounds)} candidates): {found}; "
                f"{sum(x.wall_s for x in rounds):.1f} s + "
                f"{sum(x.compile_s for x in rounds):.1f} s compile")
        grad_ok = cfg.controller == "pid" or not hp_is_integer(cfg)
        if grad_ok and budget.steps > 0:
            cands, info = _refine_gradient(problem, group, starts, budget, dtype)
            grads += info["gradient_evaluations"]
            wall += info["refine_wall_s"]
            comp += info["refine_compile_s"]
            refine_info.append(dict(group=r["group"], **info))
            refined += cands
            log(f"  refine {r['group']} (gradient, {len(starts)} starts x {budget.steps} steps): "
                f"{min((c.loss for c in cands), default=np.inf):.6g} (starts at "
                f"{', '.join(f'{v:.4g}' for v in info['start_values'])}; "
                f"{info['infeasible_steps']} infeasible, {info['rejected_steps']} rejected steps); "
                f"{info['refine_wall_s']:.1f} s + {info['refine_compile_s']:.1f} s compile")

    # Candidates are re-checked (traces, constraints with rho) before one can win, in
    # ascending order of their recorded loss. A check compiles per static group (minutes
    # on the robot), so it stops once a feasible one is found and the next recorded loss
    # exceeds CHECK_STOP x its checked objective (it cannot win beyond the ~5 % by which
    # evaluations of one point differ between compiled calls), or after MAX_CHECKS.
    checked = []
    for c in sorted(pool + refined, key=lambda c: c.loss):
        ok = [x for x in checked if x[1].feasible]
        if ok and (c.loss > CHECK_STOP * min(x[1].objective for x in ok)
                   or len(checked) >= MAX_CHECKS):
            break
        params = dict(c.params)
        cfg = problem.group_cfg(c.group)
        hp_nb = None
        if cfg.controller == "mpc" and "hp" in params:
            # Round H_p and check the integer neighbours.
            hp = float(params["hp"])
            nbs = sorted({max(1.0, math.floor(hp)), max(1.0, math.ceil(hp))})
            if cfg.Hc is not None:
                nbs = [h for h in nbs if h >= cfg.Hc] or [float(cfg.Hc)]
            hp_nb = {}
            for h in nbs:
                ch = check(problem, c.group, {**params, "hp": h})
                hp_nb[h] = (ch.objective if ch.feasible else np.inf, ch)
            h_best = min(hp_nb, key=lambda h: hp_nb[h][0])
            params["hp"] = h_best
            ch = hp_nb[h_best][1]
            hp_nb = {h: v[0] for h, v in hp_nb.items()}
            if abs(hp - h_best) > 1e-9:
                hp_nb["real"] = hp
        else:
            ch = check(problem, c.group, params)
        rollouts += (problem.n_variants + problem.n_holdout) * (len(hp_nb) if hp_nb else 1)
        if problem.n_holdout:
            log(f"  check {group_name(c.group)} from {c.source}: {ch.objective:.6g}, feasible "
                f"{ch.feasible} (min tension {np.min(ch.min_tension):.3g} N tuning, "
                f"{np.min(ch.holdout_min_tension):.3g} N held out)")
        checked.append((c._replace(params=params, loss=ch.objective, rho=ch.rho,
                                   min_tension=float(np.min(ch.min_tension))), ch, hp_nb))
    feasible = [x for x in checked if x[1].feasible]
    if not feasible:
        raise RuntimeError("search: no feasible controller found; widen the ranges or relax "
                           "the constraints")
    best, best_check, best_nb = min(feasible, key=lambda x: x[1].objective)
    log(f"  best {group_name(best.group)} from {best.source}: {best.loss:.6g} "
        f"(rho {best.rho:.5f}, min tension {best.min_tension:.3g} N"
        + (f"; held out: {best_check.holdout_objective:.6g}, min tension "
           f"{np.min(best_check.holdout_min_tension):.3g} N)" if problem.n_holdout else ")"))

    init_check = None
    if initial is not None:
        init_check = check(problem, initial_group or {}, initial)
        rollouts += problem.n_variants + problem.n_holdout
    edges = {}
    for k, v in best.params.items():
        if k in problem.space:
            vals = np.atleast_1d(np.asarray(v, np.float64))
            for x in vals:
                e = problem.space[k].at_edge(float(x))
                if e:
                    edges[k] = e
    total = time.perf_counter() - t_all
    bud = dict(rollouts=int(rollouts), gradient_evaluations=int(grads),
               screen_candidates=int(sum(s.objective.shape[0] for s in screens.values())),
               groups=len(screens), wall_s_without_compile=float(wall),
               compile_s=float(comp), wall_s_total=float(total), refine=refine_info,
               **{f"budget_{k}": v for k, v in budget.describe().items()})
    return SearchResult(best, best_check, init_check, rows, screens, refined, edges,
                        best_nb, bud)


__all__ = [
    "Budget",
    "LOCAL_SEARCHES",
    "Candidate",
    "Check",
    "END_SPEED_TOL",
    "END_TAIL",
    "MPC_PARAMS",
    "MPC_STATIC",
    "PID_PARAMS",
    "PID_STATIC",
    "Problem",
    "Range",
    "ScreenResult",
    "SearchResult",
    "active_params",
    "apply_params",
    "as_arrays",
    "check",
    "dedupe",
    "expand_groups",
    "group_name",
    "hp_is_integer",
    "pad_candidates",
    "rho_fn",
    "screen",
    "screen_fn",
    "screen_rho",
    "search",
    "sobol",
]
