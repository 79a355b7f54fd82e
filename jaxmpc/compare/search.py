"""Running a family's candidates: the screening (step 1) and the refinement around
the weighted picks (step 3b). Each static group's programs compile once."""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from jaxmpc import rollout as ro
from jaxmpc.compare.fronts import front_data
from jaxmpc.compare.spec import SETTLE_TAIL, CompareSpec, base_cfg
from jaxmpc.tuning import constraints as cons
from jaxmpc.tuning import search as S


@functools.lru_cache(maxsize=32)
def _front_screen_fn(cfg: ro.LoopConfig, names: tuple, fixed_items: tuple):
    fixed = dict(fixed_items)
    tail = SETTLE_TAIL

    def one(params, sc):
        m = ro.rollout(cfg, S.apply_params(cfg, sc, params, fixed))
        t_end = ro.move_end_time(cfg, sc.reference)
        # Settled: the error last left the band before the window's final `tail` s.
        settled = (~m.diverged) & (t_end + m.settling_time <= cfg.duration - tail)
        return dict(sse=m.sse, du2=jnp.sum(m.rms_du**2), min_tension=m.min_tension,
                    diverged=m.diverged, settled=settled)

    return jax.jit(jax.vmap(lambda p, b: jax.vmap(lambda sc: one(p, sc))(b), in_axes=(0, None)))


@functools.lru_cache(maxsize=32)
def _front_rho_fn(cfg: ro.LoopConfig, names: tuple, fixed_items: tuple):
    fixed = dict(fixed_items)
    return jax.jit(jax.vmap(lambda p, b: jax.vmap(
        lambda sc: cons.rho_of(cfg, S.apply_params(cfg, sc, p, fixed)))(b), in_axes=(0, None)))


@dataclass
class Screen:
    """One family's evaluated candidates (K over all its groups, screened then
    refined) on V variants."""

    family: str
    group: list  # (K,) group names
    params: list  # (K,) dicts
    sse: np.ndarray  # (K, V)
    du2: np.ndarray
    min_tension: np.ndarray
    diverged: np.ndarray
    settled: np.ndarray
    rho: np.ndarray
    edges: list  # (K,) "kp:hi, ..." or ""
    wall_s: float = 0.0
    compile_s: float = 0.0
    groups: list = field(default_factory=list)
    n_screened: int = 0  # the first n_screened rows are the screening's
    evaluations: int = 0  # candidate rollouts run on every variant (padding included)


ARRAYS = ("sse", "du2", "min_tension", "diverged", "settled", "rho")


def _joined(a: Screen | None, b: Screen) -> Screen:
    """`a`'s candidates then `b`'s (b's counts and times added)."""
    if a is None:
        return b
    return Screen(a.family, a.group + b.group, a.params + b.params,
                  *(np.concatenate([getattr(a, k), getattr(b, k)]) for k in ARRAYS),
                  a.edges + b.edges, a.wall_s + b.wall_s, a.compile_s + b.compile_s,
                  a.groups + [g for g in b.groups if g not in a.groups], a.n_screened,
                  a.evaluations + b.evaluations)


class Evaluator:
    """Runs candidates of one family's static groups on every variant: each group's
    screening and rho programs are compiled once, at the size of its first call, and
    later calls (the refinement) run in chunks of that size, padded."""

    def __init__(self, spec: CompareSpec, family: str, batch):
        fam = spec.families[family]
        self.family = family
        self.prob = S.Problem(base_cfg(spec, family), batch, fam["space"], fam["groups"],
                              constraints=spec.constraints, fixed=fam["fixed"])
        self.batch = batch
        self.cpu_batch = jax.device_put(batch, jax.devices("cpu")[0])
        self.programs: dict = {}  # group name -> (screen program, rho program, chunk size)

    def names(self, group: dict) -> tuple:
        return S.active_params(self.prob, group)

    def integer_hp(self, group: dict) -> bool:
        return S.hp_is_integer(self.prob.group_cfg(group))

    def _compiled(self, group: dict, params: dict):
        name = S.group_name(group)
        if name not in self.programs:
            cfg = self.prob.group_cfg(group).replace(checkpoint=False)
            keys = tuple(params)
            fixed = tuple(sorted((k, float(v)) for k, v in self.prob.fixed.items()
                                 if k not in params))
            pc = jax.device_put(params, jax.devices("cpu")[0])
            self.programs[name] = (
                _front_screen_fn(cfg, keys, fixed).lower(params, self.batch).compile(),
                _front_rho_fn(cfg.replace(quantize=False), keys, fixed).lower(
                    pc, self.cpu_batch).compile(),
                len(next(iter(params.values()))))
        return self.programs[name]

    def run(self, group: dict, cands: dict) -> Screen:
        """The Screen of `cands` ({name: (n,)}) in `group`."""
        dtype = self.batch.model.mass.dtype
        n = len(next(iter(cands.values())))
        t0 = time.perf_counter()
        f, r, size = self._compiled(group, S.as_arrays(cands, dtype))
        t1 = time.perf_counter()
        outs, rhos = [], []
        for lo in range(0, n, size):
            chunk = {k: np.asarray(v)[lo:lo + size] for k, v in cands.items()}
            params = S.as_arrays(S.pad_candidates(chunk, size), dtype)
            m = len(next(iter(chunk.values())))
            out = jax.block_until_ready(f(params, self.batch))
            outs.append({k: np.asarray(v)[:m] for k, v in out.items()})
            rhos.append(np.asarray(r(jax.device_put(params, jax.devices("cpu")[0]),
                                     self.cpu_batch), np.float64)[:m])
        t2 = time.perf_counter()
        cat = lambda k: np.concatenate([o[k] for o in outs])  # noqa: E731
        space = self.prob.space
        plist = [{k: float(v[i]) for k, v in cands.items()} for i in range(n)]
        edges = [", ".join(f"{k}:{e}" for k, v in p.items() if (e := space[k].at_edge(v)))
                 for p in plist]
        name = S.group_name(group)
        return Screen(self.family, [name] * n, plist, cat("sse").astype(np.float64),
                      cat("du2").astype(np.float64), cat("min_tension").astype(np.float64),
                      cat("diverged"), cat("settled"), np.concatenate(rhos), edges,
                      t2 - t1, t1 - t0, [name], n, -(-n // size) * size)


def per_group(spec: CompareSpec, family: str) -> int:
    """Sobol candidates per static group of `family`: its share of n_screen."""
    return max(2, math.ceil(spec.n_screen / max(1, len(spec.families[family]["groups"]))))


def screen_family(spec: CompareSpec, family: str, batch, verbose=True,
                  evaluator: Evaluator | None = None) -> Screen:
    """Step 1: `per_group` Sobol candidates in each static group of `family`."""
    ev = evaluator or Evaluator(spec, family, batch)
    n, screen = per_group(spec, family), None
    for gi, group in enumerate(ev.prob.all_groups()):
        names = ev.names(group)
        cands = S.sobol(ev.prob.space, names, n, spec.seed + gi, ev.integer_hp(group))
        cands = {k: v[:n] for k, v in cands.items()}  # sobol rounds up to a power of 2
        if ev.integer_hp(group):
            cands = S.dedupe(cands)
        part = ev.run(group, cands)
        screen = _joined(screen, part)
        if verbose:
            print(f"  {family} {part.groups[0]}: {len(part.params)} candidates x "
                  f"{part.sse.shape[1]} variants, {part.wall_s:.1f} s + {part.compile_s:.1f} s "
                  "compile", flush=True)
    screen.n_screened = len(screen.params)
    return screen


def _local(spec: CompareSpec, ev: Evaluator, screen: Screen, group: dict, i: int, n: int,
           r: int) -> dict:
    """Up to n local Sobol candidates of round r around screen row i (of `group`), in a box
    `refine_factor / 2**r` times each range (its scale), less the points its group has run."""
    names = ev.names(group)
    if not names or n <= 0:
        return {k: np.zeros(0) for k in names}
    box = {k: ev.prob.space[k].shrink(screen.params[i][k], spec.refine["factor"] / 2**r)
           for k in names}
    c = S.sobol(box, names, n, spec.seed + 7000 + 97 * r + i, ev.integer_hp(group))
    c = S.dedupe({k: v[:n] for k, v in c.items()})
    seen = {tuple(round(p[k], 12) for k in names)
            for p, g in zip(screen.params, screen.group) if g == screen.group[i]}
    fresh = [j for j in range(len(c[names[0]]))
             if tuple(round(float(c[k][j]), 12) for k in names) not in seen]
    return {k: v[fresh] for k, v in c.items()}


def refine_family(spec: CompareSpec, screen: Screen, ev: Evaluator, n_nominal: int,
                  kinds: list, verbose=True) -> Screen:
    """Step 3b (`[budget] refine_rounds`): rounds of local Sobol candidates around the
    points the du weights pick. Each round has the same budget for both families,
    `refine_per_pick` x weights x front kinds candidates, split equally over the
    family's distinct picks (weights that pick the same point share it); a pick with
    fewer new points than its share (an integer H_p already run exhaustively) passes
    the rest to the family's other picks. A pick's candidates fill a box
    `refine_factor / 2**r` times its group's ranges around it (log scale where the
    range is). They join the screen, so no pick gets worse; points seen before are
    not rerun."""
    cfg = base_cfg(spec, screen.family)
    groups = {S.group_name(g): g for g in ev.prob.all_groups()}
    budget = spec.refine["per_pick"] * len(spec.du_weights) * len(kinds)
    for r in range(spec.refine["rounds"]):
        picks = sorted({p for k in kinds for p in front_data(spec, screen, n_nominal, k,
                                                             cfg)["picks"] if p >= 0})
        if not picks:
            break
        split = lambda n, among: {i: n // len(among) + (j < n % len(among))  # noqa: E731
                                  for j, i in enumerate(among)}
        share = split(budget, picks)
        local = {i: _local(spec, ev, screen, groups[screen.group[i]], i, share[i], r)
                 for i in picks}
        count = {i: len(next(iter(c.values()), ())) for i, c in local.items()}
        short = budget - sum(count.values())
        open_ = [i for i in picks if count[i] == share[i] > 0]
        if short > 0 and open_:
            for i, extra in split(short, open_).items():
                local[i] = _local(spec, ev, screen, groups[screen.group[i]], i,
                                  share[i] + extra, r)
        for gname in dict.fromkeys(screen.group[i] for i in picks):
            idx = [i for i in picks if screen.group[i] == gname]
            names = ev.names(groups[gname])
            cands = S.dedupe({k: np.concatenate([local[i][k] for i in idx]) for k in names})
            if not names or not len(cands[names[0]]):
                continue
            part = ev.run(groups[gname], cands)
            screen = _joined(screen, part)
            if verbose:
                print(f"  {screen.family} {gname} refine round {r + 1}: {len(idx)} picks, "
                      f"{len(part.params)} candidates, {part.wall_s:.1f} s", flush=True)
    return screen
