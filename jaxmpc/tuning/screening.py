"""Screening: Sobol candidates of one static group in one compiled call, their
spectral radius, and the final check of a point (used by `search`)."""


from __future__ import annotations

import functools
import math
import time
from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxmpc import pid
from jaxmpc.core.cache import exported
from jaxmpc.rollout import LoopConfig, Scenario
from jaxmpc.tuning import constraints as cons
from jaxmpc.tuning.objective import aggregate, variant_loss
from jaxmpc.tuning.problem import Problem, Range
from jaxmpc.tuning.settings import LossWeights, Objective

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


def dedupe(cands: dict) -> dict:
    """Drops repeated candidates (integer H_p grids collapse)."""
    names = sorted(cands)
    if not names:
        return cands
    arr = np.stack([cands[n] for n in names], 1)
    _, idx = np.unique(arr, axis=0, return_index=True)
    idx = np.sort(idx)
    return {n: cands[n][idx] for n in names}


def apply_params(cfg: LoopConfig, sc: Scenario, params: dict, fixed: dict) -> Scenario:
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
def screen_fn(cfg: LoopConfig, weights: LossWeights, objective: Objective,
               names: tuple, fixed_items: tuple):
    fixed = dict(fixed_items)

    def one(params, sc):
        loss, div, m = variant_loss(cfg, apply_params(cfg, sc, params, fixed), weights)
        return dict(loss=loss, sse=m.sse, min_tension=m.min_tension, diverged=div)

    def per_candidate(params, batch):
        out = jax.vmap(lambda sc: one(params, sc))(batch)
        out["objective"] = aggregate(out["loss"], objective)
        return out

    return jax.jit(jax.vmap(per_candidate, in_axes=(0, None)))


@functools.lru_cache(maxsize=64)
def jacobian_fn(cfg: LoopConfig, names: tuple, fixed_items: tuple):
    """jit: (params {name: (K,)}, batch) -> (K, N, m, m) closed-loop Jacobians
    at the operating point of every candidate and variant."""
    fixed = dict(fixed_items)

    def per_candidate(params, batch):
        return jax.vmap(lambda sc: cons.jacobian_of(cfg, apply_params(cfg, sc, params, fixed)))(
            batch)

    return jax.jit(jax.vmap(per_candidate, in_axes=(0, None)))


@functools.lru_cache(maxsize=64)
def rho_fn(cfg: LoopConfig, names: tuple, fixed_items: tuple):
    """jit: (params {name: (K,)}, batch) -> (K,) worst rho over the variants, in-graph."""
    fixed = dict(fixed_items)

    def per_candidate(params, batch):
        rho = jax.vmap(lambda sc: cons.rho_of(cfg, apply_params(cfg, sc, params, fixed)))(batch)
        return jnp.max(rho)

    return jax.jit(jax.vmap(per_candidate, in_axes=(0, None)))


_COMPILED: dict = {}  # (jitted fn, argument shapes) -> executable, for this process


def _compiled(fn, args: tuple, program: tuple):
    """The executable of the jitted `fn` for `args`: compiled once per process and
    argument shapes, traced once over runs (`cache.exported`, keyed on `program`:
    the static arguments `fn` was built from)."""
    leaves, tree = jax.tree_util.tree_flatten(args)
    key = (fn, tree, tuple((np.shape(x), str(getattr(x, "dtype", type(x)))) for x in leaves))
    if key not in _COMPILED:
        _COMPILED[key] = exported(fn, args, repr(program)).lower(*args).compile()
    return _COMPILED[key]


def _timed(fn, args: tuple, program: tuple):
    """(output, run time [s], compile time [s]) of fn(*args) (`_compiled`: an
    executable compiled earlier for the same shapes costs no compile time)."""
    t0 = time.perf_counter()
    compiled = _compiled(fn, args, program)
    t1 = time.perf_counter()
    out = jax.block_until_ready(compiled(*args))
    return out, time.perf_counter() - t1, t1 - t0


def as_arrays(params: dict, dtype) -> dict:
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
    params = as_arrays(candidates, dtype)
    fixed = tuple(sorted((k, float(v)) for k, v in problem.fixed.items() if k not in params))
    static = (cfg, problem.loss, problem.objective, tuple(params), fixed)
    out, wall, comp = _timed(screen_fn(*static), (params, problem.batch), ("screen",) + static)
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
    its operating point (inf for a non-finite Jacobian). The Jacobians come from
    one compiled call, their eigenvalues from NumPy on the host: kept out of the
    graph, the call stays in the persistent compile cache (an executable with a
    host callback is never cached), and XLA's batched CPU eig, which hung twice
    in a robot general-MPC group (every thread in a futex wait), is not used."""
    cfg = problem.group_cfg(group).replace(quantize=False, checkpoint=False)
    dtype = problem.batch.model.mass.dtype
    params = as_arrays(candidates, dtype)
    if not params:
        params = {}
    fixed = tuple(sorted((k, float(v)) for k, v in problem.fixed.items() if k not in params))
    static = (cfg, tuple(params), fixed)
    J, wall, comp = _timed(jacobian_fn(*static), (params, problem.batch), ("jacobian",) + static)
    t0 = time.perf_counter()
    rho = cons.rho_from_jacobians(np.asarray(J), cons.drop_for(cfg))
    wall += time.perf_counter() - t0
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
      holdout_objective: the objective on the held-out variants (nan without
        `constraints.holdout`): reported, never searched on.
      holdout_min_tension (M,), holdout_diverged (M,): per held-out variant
        (empty without); `feasible` requires the floor and no divergence there.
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
    holdout_objective: float = float("nan")
    holdout_min_tension: np.ndarray = np.zeros(0)
    holdout_diverged: np.ndarray = np.zeros(0, bool)


END_TAIL = 0.2  # s: the end of the window inspected by `check`
END_SPEED_TOL = 0.5  # rad/s: "stopped", about 1.3 velocity quanta of the robot's encoder


@functools.lru_cache(maxsize=64)
def _check_fn(cfg: LoopConfig, weights: LossWeights, fixed_items: tuple):
    fixed = dict(fixed_items)
    tail = int(round(END_TAIL / cfg.Ts))

    def one(pv, sc):
        sc = apply_params(cfg, sc, pv, fixed)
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
    window ends after the plant has settled; with `constraints.holdout` also on
    the held-out variants (their objective reported, their constraints required)."""
    cfg = problem.group_cfg(group).replace(checkpoint=False).replace(traces=True)
    dtype = problem.batch.model.mass.dtype
    n = cfg.n_joints
    fixed = tuple(sorted((k, float(v)) for k, v in problem.fixed.items() if k not in params))
    # Every parameter as (n,): one compiled check per group, whatever the shapes.
    pv = {k: jnp.broadcast_to(jnp.asarray(np.asarray(v, np.float64), dtype), (n,))
          if k not in ("hp", "lam") else jnp.asarray(float(np.asarray(v).ravel()[0]), dtype)
          for k, v in sorted(params.items())}
    check_static = (cfg, problem.loss, fixed)

    def run(batch):  # the check program on a batch of variants (tuning or held out)
        args = (pv, batch)
        return {k: np.asarray(v) for k, v in _compiled(
            _check_fn(*check_static), args, ("check",) + check_static)(*args).items()}

    out = run(problem.batch)
    rho_static = (problem.group_cfg(group).replace(quantize=False, checkpoint=False), tuple(pv),
                  fixed)
    args = (jax.tree_util.tree_map(lambda x: x[None], pv), problem.batch)
    rho = float(np.max(_compiled(rho_fn(*rho_static), args, ("rho",) + rho_static)(*args)))
    obj = float(aggregate(jnp.asarray(out["loss"]), problem.objective))
    c = problem.constraints
    feas = bool(cons.feasible(c, np.array([rho]), np.array([np.min(out["min_tension"])]),
                              np.array([np.any(out["diverged"])]))[0])
    end_speed = float(np.max(out["end_speed"]))
    end_error = float(np.max(out["end_error"]))
    settled = end_error <= cfg.band and (cfg.task != "position" or end_speed <= END_SPEED_TOL)
    held = {}
    if problem.n_holdout:
        # The held-out draws: the plain floor (no margin) and no divergence, on variants
        # nothing was searched on; rho is left to the tuning variants (a held-out
        # variant differs by its noise draws, which the noise-free linearisation omits).
        h = run(problem.holdout)
        held = dict(holdout_objective=float(aggregate(jnp.asarray(h["loss"]), problem.objective)),
                    holdout_min_tension=h["min_tension"], holdout_diverged=h["diverged"])
        feas &= bool(np.min(h["min_tension"]) >= c.tension_floor)
        if not c.allow_divergence:
            feas &= not bool(np.any(h["diverged"]))
    return Check(obj, out["loss"], out["sse"], out["min_tension"], out["diverged"], rho, feas,
                 end_speed, end_error, bool(settled), **held)
