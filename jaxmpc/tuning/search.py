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
  3. Refinement. The best `top_k` feasible points of the best `refine_groups`
     groups start `jaxmpc.tuning.tune` (multi-start from those points; PID
     per joint from the shared point; MPC the real H_p of the closed-form
     linear law), with the constraints as a rejection test in every step.
     Parameters the gradient cannot reach (an integer H_p under the preview
     or the general law, whose horizon is a mask; lambda) are refined by a
     second, local Sobol screening of the same number of rollouts in a box
     shrunk around the best point.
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

import dataclasses
import functools
import itertools
import math
import time
from dataclasses import dataclass, field
from typing import Any, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxmpc import pid, rollout as ro
from jaxmpc.rollout import LoopConfig, Scenario
from jaxmpc.tuning import constraints as cons
from jaxmpc.tuning.objective import aggregate, variant_loss
from jaxmpc.tuning.settings import LossWeights, Objective

PID_PARAMS = ("kp", "ki", "kd", "tau_f", "kb")
MPC_PARAMS = ("hp", "lam")
PID_STATIC = ("derivative", "anti_windup")
MPC_STATIC = ("reference", "disturbance", "Hc")


@dataclass(frozen=True)
class Range:
    """A search range [lo, hi]; `log` scale (default) or linear; `integer`
    rounds the screened values (H_p under laws that mask the horizon)."""

    lo: float
    hi: float
    log: bool = True
    integer: bool = False

    def __post_init__(self):
        if not (math.isfinite(self.lo) and math.isfinite(self.hi) and self.lo < self.hi):
            raise ValueError(f"range: got [{self.lo}, {self.hi}]; expected finite lo < hi")
        if self.log and self.lo <= 0:
            raise ValueError(f"range: got lo = {self.lo}; a log-scale range needs lo > 0")

    def from_unit(self, u: np.ndarray) -> np.ndarray:
        u = np.asarray(u, np.float64)
        if self.log:
            v = np.exp(np.log(self.lo) + u * (np.log(self.hi) - np.log(self.lo)))
        else:
            v = self.lo + u * (self.hi - self.lo)
        v = np.clip(v, self.lo, self.hi)
        return np.round(v) if self.integer else v

    def at_edge(self, v: float, rel: float = 0.02) -> str | None:
        """'lo' / 'hi' when v lies within `rel` of the range (in its scale) of an edge."""
        if self.log:
            x = (math.log(max(v, 1e-300)) - math.log(self.lo)) / (math.log(self.hi) - math.log(self.lo))
        else:
            x = (v - self.lo) / (self.hi - self.lo)
        if x <= rel:
            return "lo"
        if x >= 1 - rel:
            return "hi"
        return None

    def shrink(self, centre: float, factor: float) -> "Range":
        """A box `factor` times as wide around centre, clipped to this range."""
        if self.log:
            half = 0.5 * factor * (math.log(self.hi) - math.log(self.lo))
            c = math.log(min(max(centre, self.lo), self.hi))
            lo, hi = math.exp(max(c - half, math.log(self.lo))), math.exp(min(c + half, math.log(self.hi)))
        else:
            half = 0.5 * factor * (self.hi - self.lo)
            lo, hi = max(centre - half, self.lo), min(centre + half, self.hi)
        if self.integer:
            lo, hi = math.floor(lo), math.ceil(hi)
            if hi <= lo:
                hi = lo + 1
        return Range(lo, hi, self.log, self.integer)


@dataclass(frozen=True)
class Budget:
    """Search effort (equal for the controllers being compared).

    Attributes:
      n_screen: Sobol candidates per static group (rounded up to a power of 2).
      top_k: refinement starts per refined group (the best feasible screened
        points).
      refine_groups: how many groups (ranked by their best feasible screened
        objective) are refined.
      steps: gradient steps per refinement.
      learning_rate, clip_norm, schedule: the optimiser's (Adam on log-gains).
      local_screen: candidates of the local (shrunk-box) re-screening used for
        parameters without a gradient (0 = none); `local_factor` the box's
        width relative to the full range.
      rho_check: "all" (rho of every screened candidate) or an integer: rho
        only for that many best candidates by loss.
    """

    n_screen: int = 1024
    top_k: int = 4
    refine_groups: int = 2
    steps: int = 30
    learning_rate: float = 0.1
    clip_norm: float = 1.0
    schedule: str = "cosine"
    local_screen: int = 256
    local_factor: float = 0.15
    rho_check: Any = "all"

    def describe(self) -> dict:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class Problem:
    """One tuning problem.

    Attributes:
      cfg: the base LoopConfig (plant, task, controller, duration, quantize);
        each group overrides some of its static fields.
      batch: the tuning variants (a batched Scenario, `jaxmpc.tuning.make_variants`),
        in the dtype of the search.
      space: parameter name -> Range (PID: kp ki kd tau_f kb; MPC: hp lam).
      groups: static groups, each a dict of LoopConfig overrides
        (e.g. {"derivative": "error"}); () = the base cfg only.
      loss: LossWeights (the paper's criterion: sse).
      objective: Objective over the variants.
      constraints: jaxmpc.constraints.Constraints.
      fixed: parameter values that are not searched (e.g. {"kb": 0.0}).
    """

    cfg: LoopConfig
    batch: Scenario
    space: dict
    groups: tuple = ()
    loss: LossWeights = LossWeights()
    objective: Objective = Objective()
    constraints: cons.Constraints = cons.Constraints()
    fixed: dict = field(default_factory=dict)

    def __hash__(self):  # identity: a Problem holds arrays
        return id(self)

    def group_cfg(self, group: dict) -> LoopConfig:
        g = dict(group)
        return self.cfg.replace(traces=False, **g)

    def all_groups(self) -> tuple:
        return tuple(self.groups) or ({},)

    @property
    def n_variants(self) -> int:
        return int(jax.tree_util.tree_leaves(self.batch)[0].shape[0])


def group_name(group: dict) -> str:
    if not group:
        return "base"
    return ",".join(f"{k}={v}" for k, v in sorted(group.items(), key=lambda kv: kv[0]))


def expand_groups(static: dict) -> tuple:
    """All combinations of static choices {name: [values]}, as dicts (MPC:
    "preview" needs the closed forms, so combinations of preview with H_c set
    are dropped; H_c "none"/None is the closed form)."""
    names = sorted(static)
    out = []
    for combo in itertools.product(*(static[n] for n in names)):
        g = {n: (None if (n == "Hc" and v in ("none", None, 0)) else v) for n, v in zip(names, combo)}
        if g.get("reference") == "preview" and g.get("Hc") is not None:
            continue
        out.append(g)
    return tuple(out)


def active_params(problem: Problem, group: dict) -> tuple[str, ...]:
    """The searched parameters that matter in this group (kb only with
    back-calculation; lam only with the general solver, H_c set)."""
    cfg = problem.group_cfg(group)
    names = []
    for n in problem.space:
        if n == "kb" and cfg.anti_windup != "back_calculation":
            continue
        if n == "lam" and cfg.Hc is None:
            continue
        names.append(n)
    return tuple(names)


def hp_is_integer(cfg: LoopConfig) -> bool:
    """H_p is a mask (integer) under the preview and the general laws; a real
    number in the closed-form linear laws (P1, P2, P3 or 1 + 2 H_p)."""
    return cfg.controller == "mpc" and (cfg.reference == "preview" or cfg.Hc is not None)


# ------------------------------------------------------------------ candidates


def sobol(space: dict, names: Sequence[str], n: int, seed: int, integer_hp: bool = False) -> dict:
    """n (a power of 2, rounded up) scrambled Sobol points over `names` of `space`:
    {name: (n,) float64}."""
    from scipy.stats import qmc

    m = max(0, math.ceil(math.log2(max(n, 1))))
    names = list(names)
    if not names:
        return {}
    u = qmc.Sobol(len(names), scramble=True, seed=seed).random_base2(m)
    out = {}
    for i, name in enumerate(names):
        r = space[name]
        if name == "hp" and integer_hp and not r.integer:
            r = Range(r.lo, r.hi, r.log, True)
        out[name] = r.from_unit(u[:, i])
    return out


def _dedupe(cands: dict) -> dict:
    """Drops repeated candidates (integer H_p grids collapse)."""
    names = sorted(cands)
    if not names:
        return cands
    arr = np.stack([cands[n] for n in names], 1)
    _, idx = np.unique(arr, axis=0, return_index=True)
    idx = np.sort(idx)
    return {n: cands[n][idx] for n in names}


def _apply(cfg: LoopConfig, sc: Scenario, params: dict, fixed: dict) -> Scenario:
    """sc with the candidate's parameters (scalars, shared by the joints)."""
    n = cfg.n_joints
    dtype = sc.model.mass.dtype
    vals = {**fixed, **params}
    g = sc.pid
    gains = {}
    for name in pid.PIDGains._fields:
        base = jnp.broadcast_to(jnp.asarray(getattr(g, name), dtype), (n,))
        gains[name] = jnp.broadcast_to(jnp.asarray(vals[name], dtype), (n,)) if name in vals else base
    mp = sc.mpc
    if "hp" in vals:
        mp = mp._replace(Hp=jnp.asarray(vals["hp"], mp.Hp.dtype))
    if "lam" in vals:
        mp = mp._replace(lam=jnp.asarray(vals["lam"], dtype) * jnp.eye(n, dtype=dtype))
    return sc._replace(pid=pid.PIDGains(**gains), mpc=mp)


class ScreenResult(NamedTuple):
    """What `screen` returns for K candidates and N variants (numpy).

    Attributes:
      params: {name: (K,)} the candidates.
      objective: (K,) the objective over the variants (aggregate).
      loss, sse, min_tension: (K, N); diverged: (K, N) bool.
      rho: (K,) worst spectral radius over variants (nan where not computed).
      feasible: (K,) bool (rho not computed counts as infeasible).
      wall_s, compile_s: run and compile time of the screening call [s].
    """

    params: dict
    objective: np.ndarray
    loss: np.ndarray
    sse: np.ndarray
    min_tension: np.ndarray
    diverged: np.ndarray
    rho: np.ndarray
    feasible: np.ndarray
    wall_s: float
    compile_s: float


@functools.lru_cache(maxsize=64)
def _screen_fn(cfg: LoopConfig, weights: LossWeights, objective: Objective,
               names: tuple, fixed_items: tuple):
    fixed = dict(fixed_items)

    def one(params, sc):
        loss, div, m = variant_loss(cfg, _apply(cfg, sc, params, fixed), weights)
        return dict(loss=loss, sse=m.sse, min_tension=m.min_tension, diverged=div)

    def per_candidate(params, batch):
        out = jax.vmap(lambda sc: one(params, sc))(batch)
        out["objective"] = aggregate(out["loss"], objective)
        return out

    return jax.jit(jax.vmap(per_candidate, in_axes=(0, None)))


@functools.lru_cache(maxsize=64)
def _rho_fn(cfg: LoopConfig, names: tuple, fixed_items: tuple):
    fixed = dict(fixed_items)

    def per_candidate(params, batch):
        rho = jax.vmap(lambda sc: cons.rho_of(cfg, _apply(cfg, sc, params, fixed)))(batch)
        return jnp.max(rho)

    return jax.jit(jax.vmap(per_candidate, in_axes=(0, None)))


def _timed(fn, *args):
    t0 = time.perf_counter()
    compiled = fn.lower(*args).compile()
    t1 = time.perf_counter()
    out = jax.block_until_ready(compiled(*args))
    return out, time.perf_counter() - t1, t1 - t0


def _as_arrays(params: dict, dtype) -> dict:
    return {k: jnp.asarray(np.asarray(v, np.float64), dtype) for k, v in sorted(params.items())}


def screen(problem: Problem, group: dict, candidates: dict, *, rho: bool | int = False
           ) -> ScreenResult:
    """Evaluates K candidates {name: (K,)} of one static group on every
    tuning variant in one compiled call: jit(vmap over candidates of vmap over
    variants of rollout). With rho=True also the spectral radius of every
    candidate (`screen_rho`); rho=int: only for that many best by objective.
    Candidates are shared by all joints."""
    cfg = problem.group_cfg(group).replace(checkpoint=False)
    dtype = problem.batch.model.mass.dtype
    params = _as_arrays(candidates, dtype)
    fixed = tuple(sorted((k, float(v)) for k, v in problem.fixed.items() if k not in params))
    fn = _screen_fn(cfg, problem.loss, problem.objective, tuple(params), fixed)
    out, wall, comp = _timed(fn, params, problem.batch)
    out = {k: np.asarray(v) for k, v in out.items()}
    K = out["objective"].shape[0]
    rho_v = np.full(K, np.nan)
    if rho:
        order = np.argsort(out["objective"], kind="stable")
        pick = order if rho is True else order[:int(rho)]
        sub = {k: np.asarray(v)[pick] for k, v in candidates.items()}
        r, w2, c2 = screen_rho(problem, group, sub, timed=True)
        rho_v[pick] = r
        wall += w2
        comp += c2
    c = problem.constraints
    worst_t = np.min(out["min_tension"], axis=1)
    div = np.any(out["diverged"], axis=1)
    feas = cons.feasible(c, np.where(np.isnan(rho_v), np.inf, rho_v), worst_t, div)
    return ScreenResult({k: np.asarray(v, np.float64) for k, v in candidates.items()},
                        out["objective"].astype(np.float64), out["loss"], out["sse"],
                        out["min_tension"], out["diverged"], rho_v, feas, wall, comp)


def screen_rho(problem: Problem, group: dict, candidates: dict, *, timed: bool = False):
    """(K,) worst spectral radius over the tuning variants of each candidate at
    its operating point (one compiled call; inf for a non-finite Jacobian)."""
    cfg = problem.group_cfg(group).replace(quantize=False, checkpoint=False)
    dtype = problem.batch.model.mass.dtype
    params = _as_arrays(candidates, dtype)
    if not params:
        params = {}
    fixed = tuple(sorted((k, float(v)) for k, v in problem.fixed.items() if k not in params))
    fn = _rho_fn(cfg, tuple(params), fixed)
    out, wall, comp = _timed(fn, params, problem.batch)
    rho = np.asarray(out, np.float64)
    return (rho, wall, comp) if timed else rho


# ------------------------------------------------------------------ checks


class Check(NamedTuple):
    """The final check of one controller on the tuning variants.

    Attributes:
      objective: the objective; losses, sse, min_tension (N,); diverged (N,).
      rho: worst spectral radius over the variants; feasible: every constraint.
      end_speed: max |true joint speed| over the last `tail` s of the window
        [rad/s] (position tasks; for velocity tasks the speed error).
      end_error: max |tracking error| over the last `tail` s.
      settled: the plant has stopped moving (position: end_speed below
        `speed_tol`) and the error sits in the settling band at the end of the
        window: a loss window that ends while the plant still moves is a bug.
    """

    objective: float
    losses: np.ndarray
    sse: np.ndarray
    min_tension: np.ndarray
    diverged: np.ndarray
    rho: float
    feasible: bool
    end_speed: float
    end_error: float
    settled: bool


END_TAIL = 0.2  # s: the end of the window inspected by `check`
END_SPEED_TOL = 0.5  # rad/s: "stopped", about 1.3 velocity quanta of the robot's encoder


@functools.lru_cache(maxsize=64)
def _check_fn(cfg: LoopConfig, weights: LossWeights, fixed_items: tuple):
    fixed = dict(fixed_items)
    tail = int(round(END_TAIL / cfg.Ts))

    def one(pv, sc):
        sc = _apply(cfg, sc, pv, fixed)
        loss, div, m = variant_loss(cfg, sc, weights)
        tr = m.traces
        err = jnp.max(jnp.abs(tr.y[-tail:] - tr.ref[-tail:]))
        # The true joint speed at the end (finite differences of the true angle) for
        # position tasks; the speed error for velocity tasks.
        speed = (jnp.max(jnp.abs(jnp.diff(tr.y[-tail:], axis=0))) / cfg.Ts
                 if cfg.task == "position" else err)
        return dict(loss=loss, sse=m.sse, min_tension=m.min_tension, diverged=div,
                    end_error=err, end_speed=speed)

    return jax.jit(lambda pv, batch: jax.vmap(lambda sc: one(pv, sc))(batch))


def check(problem: Problem, group: dict, params: dict) -> Check:
    """Re-evaluates one controller (params: scalars or (n,) arrays) on every
    tuning variant with traces: objective, constraints, and whether the loss
    window ends after the plant has settled."""
    cfg = problem.group_cfg(group).replace(checkpoint=False).replace(traces=True)
    dtype = problem.batch.model.mass.dtype
    n = cfg.n_joints
    fixed = tuple(sorted((k, float(v)) for k, v in problem.fixed.items() if k not in params))
    # Every parameter as (n,): one compiled check per group, whatever the shapes.
    pv = {k: jnp.broadcast_to(jnp.asarray(np.asarray(v, np.float64), dtype), (n,))
          if k not in ("hp", "lam") else jnp.asarray(float(np.asarray(v).ravel()[0]), dtype)
          for k, v in sorted(params.items())}
    out = {k: np.asarray(v) for k, v in _check_fn(cfg, problem.loss, fixed)(
        pv, problem.batch).items()}
    rcfg = problem.group_cfg(group).replace(quantize=False, checkpoint=False)
    rho = float(np.max(_rho_fn(rcfg, tuple(pv), fixed)(
        jax.tree_util.tree_map(lambda x: x[None], pv), problem.batch)))
    obj = float(aggregate(jnp.asarray(out["loss"]), problem.objective))
    c = problem.constraints
    feas = bool(cons.feasible(c, np.array([rho]), np.array([np.min(out["min_tension"])]),
                              np.array([np.any(out["diverged"])]))[0])
    end_speed = float(np.max(out["end_speed"]))
    end_error = float(np.max(out["end_error"]))
    settled = end_error <= cfg.band and (cfg.task != "position" or end_speed <= END_SPEED_TOL)
    return Check(obj, out["loss"], out["sse"], out["min_tension"], out["diverged"], rho, feas,
                 end_speed, end_error, bool(settled))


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
        batch = jax.vmap(lambda sc: _apply(cfg, sc, fixed, problem.fixed))(problem.batch)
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


CHECK_STOP = 1.2
MAX_CHECKS = 4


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
            cands = _dedupe(cands)
        sr = screen(problem, group, cands, rho=True if budget.rho_check == "all"
                    else int(budget.rho_check))
        K = sr.objective.shape[0]
        rollouts += K * problem.n_variants
        wall += sr.wall_s
        comp += sr.compile_s
        name = group_name(group)
        screens[name] = sr
        nf = int(np.sum(sr.feasible))
        obj = np.where(sr.feasible, sr.objective, np.inf)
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
        order = [i for i in np.argsort(np.where(sr.feasible, sr.objective, np.inf), kind="stable")
                 if sr.feasible[i]][:budget.top_k]
        starts = [_scalar_params(sr, i) for i in order]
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
        names = active_params(problem, group)
        no_grad = [k for k in names if k == "lam" or (k == "hp" and hp_is_integer(cfg))]
        if budget.local_screen and no_grad and cfg.controller == "mpc":
            # A local Sobol re-screening around the best point, for what the gradient
            # cannot reach (lambda; an integer H_p): the same rollouts budget for MPC.
            c0 = starts[0]
            space = {k: (problem.space[k].shrink(c0[k], budget.local_factor) if k in no_grad
                         else problem.space[k]) for k in names}
            loc = sobol(space, no_grad, budget.local_screen, seed + 1000,
                        hp_is_integer(cfg))
            for k in names:
                if k not in no_grad:
                    loc[k] = np.full(len(next(iter(loc.values()))), c0[k])
            loc = _dedupe(loc)
            lr = screen(problem, group, loc, rho=True)
            rollouts += lr.objective.shape[0] * problem.n_variants
            wall += lr.wall_s
            comp += lr.compile_s
            obj = np.where(lr.feasible, lr.objective, np.inf)
            ib = int(np.argmin(obj))
            if np.isfinite(obj[ib]):
                refined.append(Candidate(group, _scalar_params(lr, ib), float(obj[ib]),
                                         float(lr.rho[ib]), float(np.min(lr.min_tension[ib])),
                                         "local screen"))
            log(f"  local screen {r['group']} ({lr.objective.shape[0]} candidates): "
                f"{obj[ib]:.6g}")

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
        rollouts += problem.n_variants * (len(hp_nb) if hp_nb else 1)
        checked.append((c._replace(params=params, loss=ch.objective, rho=ch.rho,
                                   min_tension=float(np.min(ch.min_tension))), ch, hp_nb))
    feasible = [x for x in checked if x[1].feasible]
    if not feasible:
        raise RuntimeError("search: no feasible controller found; widen the ranges or relax "
                           "the constraints")
    best, best_check, best_nb = min(feasible, key=lambda x: x[1].objective)
    log(f"  best {group_name(best.group)} from {best.source}: {best.loss:.6g} "
        f"(rho {best.rho:.5f}, min tension {best.min_tension:.3g} N)")

    init_check = None
    if initial is not None:
        init_check = check(problem, initial_group or {}, initial)
        rollouts += problem.n_variants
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


__all__ = ["Budget", "Candidate", "Check", "Problem", "Range", "ScreenResult", "SearchResult",
           "active_params", "check", "expand_groups", "group_name", "hp_is_integer", "screen",
           "screen_rho", "search", "sobol"]
