"""From evaluated candidates to fronts: the weighted picks (vmapped over weights), the
non-dominated set, CVaR coordinates, and which family dominates where."""

from __future__ import annotations

import functools
import math
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np

from jaxmpc import rollout as ro
from jaxmpc.compare.spec import CompareSpec
from jaxmpc.tuning import constraints as cons
from jaxmpc.tuning.objective import aggregate
from jaxmpc.tuning.settings import Objective

if TYPE_CHECKING:
    from jaxmpc.compare.search import Screen


def cvar(x: np.ndarray, alpha: float, axis=-1) -> np.ndarray:
    """CVaR_alpha along `axis` (jaxmpc.tuning.aggregate's definition, numpy)."""
    x = np.moveaxis(np.asarray(x, np.float64), axis, -1)
    N = x.shape[-1]
    k = alpha * N
    worst = -np.sort(-x, axis=-1)
    w = np.clip(k - np.arange(N), 0.0, 1.0)
    return np.sum(worst * w, -1) / k


def _agg(x, kind, alpha):
    return np.mean(x, -1) if kind == "nominal" else cvar(x, alpha)


@functools.partial(jax.jit, static_argnames=("kind", "alpha"))
def weighted_objectives(sse, du2, weights, kind: str, alpha: float):
    """(W, K) objective of every candidate at every weight: aggregate over the
    variants of sse + w * du2, vmapped over weights and candidates."""
    obj = Objective("mean" if kind == "nominal" else "cvar", alpha)

    def at(w):
        return jax.vmap(lambda s, d: aggregate(s + w * d, obj))(sse, du2)

    return jax.vmap(at)(weights)


def nondominated(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Indices of the points not dominated in (x, y) (both minimised), by x."""
    order = np.lexsort((y, x))
    keep, best = [], np.inf
    for i in order:
        if y[i] < best:
            keep.append(i)
            best = y[i]
    return np.asarray(keep, int)


def front_data(spec: CompareSpec, sc: Screen, n_nominal: int, kind: str, cfg: ro.LoopConfig):
    """Coordinates, feasibility, weighted picks and the non-dominated set of one
    family on one front kind."""
    V = sc.sse.shape[1]
    sl = slice(0, n_nominal) if kind == "nominal" else slice(n_nominal, V)
    alpha = float(spec.compare["alpha"])
    T, n = cfg.n_steps, cfg.n_joints
    sse, du2 = sc.sse[:, sl], sc.du2[:, sl]
    err = _agg(np.sqrt(sse / (T * n)), kind, alpha)  # RMS error [rad or rad/s]
    du = _agg(np.sqrt(du2 / n), kind, alpha)  # RMS du [A]
    rho = np.max(sc.rho[:, sl], 1)
    feas = cons.feasible(spec.constraints, rho, np.min(sc.min_tension[:, sl], 1),
                         np.any(sc.diverged[:, sl], 1)) & np.all(sc.settled[:, sl], 1)
    W = np.asarray(spec.du_weights, np.float64)
    obj = np.asarray(weighted_objectives(jnp.asarray(sse), jnp.asarray(du2), jnp.asarray(W),
                                         kind, alpha), np.float64)
    obj = np.where(feas[None], obj, np.inf)
    picks = [int(np.argmin(o)) if np.isfinite(np.min(o)) else -1 for o in obj]
    fi = np.nonzero(feas)[0]
    nd = fi[nondominated(du[fi], err[fi])] if fi.size else np.zeros(0, int)
    return dict(err=err, du=du, rho=rho, feasible=feas, picks=picks, slice=sl,
                pick_objective=[float(obj[i, p]) if p >= 0 else math.inf
                                for i, p in enumerate(picks)], nondominated=nd)


def dominance(fronts: dict) -> list[dict]:
    """Intervals of RMS du over which one family reaches the lower error with at
    most that du: fronts {family: (du (M,), err (M,)) of its non-dominated points}.
    Returns [{lo, hi, winner, ...}] with hi = inf for the last."""
    xs = sorted({float(x) for d, _ in fronts.values() for x in d})
    if not xs:
        return []

    def best(fam, x):
        d, e = fronts[fam]
        m = d <= x
        return float(np.min(e[m])) if np.any(m) else math.inf

    out = []
    for i, x in enumerate(xs):
        vals = {f: best(f, x) for f in fronts}
        w = min(vals, key=vals.get)
        if not np.isfinite(vals[w]):
            continue
        others = [v for f, v in vals.items() if f != w]
        alone = not (others and np.isfinite(min(others)))
        row = dict(lo=x, winner=w, error=vals[w], alone=alone,
                   other_error=min(others) if others else math.inf)
        if out and out[-1]["winner"] == w and out[-1]["alone"] == alone:
            continue
        if out:
            out[-1]["hi"] = x
        out.append(row)
    if out:
        out[-1]["hi"] = math.inf
    return out


def statement(intervals: list[dict], kind: str, unit_err: str) -> str:
    if not intervals:
        return f"{kind}: no feasible candidate on either side"
    parts = []
    for i, iv in enumerate(intervals):
        w = iv["winner"].upper()
        alone = iv["alone"]
        if iv["hi"] == math.inf:
            rng = f"RMS du >= {iv['lo']:.3g} A"
        else:
            rng = f"{iv['lo']:.3g} A <= RMS du < {iv['hi']:.3g} A"
        tail = (" (the other family has no feasible point this smooth)" if alone else "")
        parts.append(f"{rng}: the {w} dominates{tail}")
    return f"{kind}: " + "; ".join(parts)
