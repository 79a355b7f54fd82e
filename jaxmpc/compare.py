"""Pareto fronts of tracking error against smoothness, PID against MPC (issue 12, part B).

A single loss number hides the trade-off a controller makes: a loop can track
better by working its actuator harder. `jaxmpc compare SPEC` traces, for each
controller family (PID, MPC), the front of tracking error (RMS error over
joints and steps) against smoothness (RMS du: the RMS over joints of each
joint's RMS current increment), and states which family dominates where.

Method (equal effort for both families: the same number of Sobol candidates,
criterion, constraints, variants, window, start state and instant of
comparison):

  1. Screening. Per family, `n_screen` scrambled Sobol points split equally over
     its static groups (a group whose only parameter is an integer H_p keeps its
     distinct values, so it may screen fewer)
     (`jaxmpc.search.sobol`, the ranges of the spec, gains shared by the joints)
     run on every variant (the nominal ones and the distribution's, in one
     batch) in ONE compiled call: jit(vmap over candidates of vmap over variants
     of rollout), giving each candidate's per-variant sse, sum_j rms_du_j^2,
     min tension, divergence and settling. The spectral radius of every
     candidate on every variant is one more vmapped call (`constraints.rho_of`).
  2. Feasibility: the constraints of `jaxmpc.constraints` (rho <= 1 - margin,
     min tension >= floor, no divergence) on every variant of the front in
     question, and the window ending with the error settled in the band.
  3. Weighted fronts, vmapped over weights. For every weight w on du the loss
     of a candidate on a variant is sse + w * sum_j rms_du_j^2 (the paper's
     criterion plus `tuning.LossWeights.du`), aggregated over the variants
     (mean on the nominal set; CVaR_alpha over the distribution); one vmapped
     call gives the (W, K) objective matrix, and the feasible argmin of each
     row is what a tuner at that weight would pick from this screening. The
     chosen points trace the (convex part of the) front.
     Refinement (`refine_rounds` > 0): each round adds local Sobol candidates
     around every picked point, the same number per family per round
     (`refine_family`), and the picks are made again over all candidates.
  4. The empirical front: the non-dominated feasible candidates in
     (RMS du, RMS error), which also shows the non-convex parts.
  5. Verdict: along RMS du, which family reaches the lower error with at most
     that much du (`dominance`), as intervals.

Coordinates under CVaR: each axis is the CVaR_alpha over the distribution's
variants of that metric (the mean of its worst alpha fraction); each axis is a
tail statistic of its own, so a point need not be one variant's.

Spec (TOML; validated completely before anything compiles):

    [compare]
    plant = "cable_robot"           # or "pendulum"
    task = "position"               # or "velocity"
    duration = 3.0                  # s, the loss window (from the common start state)
    quantize = true
    dtype = "float32"
    du_weights = [0.0, 0.01, 0.1]   # weights on sum_j rms_du_j^2 [1/A^2], >= 0
    alpha = 0.25                    # CVaR level of the distribution front
    [reference]                     # pendulum only (omit: the paper's Fig. 2 steps)
    velocity_steps = [0.5, 1.0]     # rad/s
    step_duration = 0.25            # s
    [nominal]                       # a variant set (jaxmpc.variants vocabulary)
    seed = 0
    [nominal.grid]
    "payload.mass" = [0.0]
    [distribution]                  # the CVaR front (omit: nominal only)
    samples = 6
    seed = 0
    [distribution.random]           # payload unknown to the model; model errors
    "payload.mass" = {dist = "uniform", low = 0.0, high = 0.3}
    "model.inertia" = {dist = "lognormal", sigma = 0.1}
    [pid]                           # ranges as in a search spec's [search]
    kp = [1.0, 3000.0]
    fixed = {kb = 0.0}
    [pid.static]
    derivative = ["error", "measurement"]
    [mpc]
    hp = [1.0, 64.0]
    [mpc.static]
    reference = ["linear", "preview"]
    [budget]
    n_screen = 512                  # Sobol candidates per family, split over its groups
    seed = 0
    refine_rounds = 0               # local rounds around the weighted picks (0: screen only)
    refine_per_pick = 32            # per round: this x weights x fronts candidates a family
    refine_factor = 0.15            # round r's box: this / 2**r of each range (its scale)
    [constraints]
    rho_margin = 0.005
    tension_floor = 0.1

Output (folder, default runs/compare/<spec name>): fronts.png, fronts.csv (the
non-dominated points of each family and front), weighted.csv (the point each
weight picks), candidates.csv (every candidate run, screened then refined), summary.json and the
verdict, printed.
"""

from __future__ import annotations

import csv
import functools
import hashlib
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxmpc import rollout as ro
from jaxmpc import variants as V
from jaxmpc.core.pytree import cast
from jaxmpc.io import fields as F
from jaxmpc.io.schema import Choice, Flag, ListOf, Number, SpecError, Table
from jaxmpc.io.toml import parse_toml
from jaxmpc.sweep.spec import plant_of
from jaxmpc.tuning import constraints as cons
from jaxmpc.tuning import search as S
from jaxmpc.tuning.evaluate import variants_from_spec
from jaxmpc.tuning.objective import aggregate
from jaxmpc.tuning.settings import DTYPES, Objective

FAMILIES = ("pid", "mpc")
FRONTS = ("nominal", "cvar")
SECTIONS = ("compare", "reference", "nominal", "distribution", "pid", "mpc", "budget",
            "constraints")
SETTLE_TAIL = 0.2  # s: the error must stay in the band over the window's last SETTLE_TAIL


def schema(plant: str) -> Table:
    """The schema of a compare spec for `plant` (the [pid]/[mpc] ranges are checked
    by the search spec's parser, `_family`)."""
    any_table = Table(keys=lambda k: None, values=_Any(), default=None)
    return Table({
        "compare": Table({
            "plant": F.PLANT,
            "task": Choice(("position", "velocity")),
            "duration": Number(0.0, 600.0, lo_open=True, unit="s"),
            "quantize": Flag(default=True),
            "dtype": Choice(DTYPES, default="float32"),
            "du_weights": ListOf(Number(0.0, None), unique=True),
            "alpha": Number(0.0, 1.0, lo_open=True, default=0.25),
            "families": ListOf(Choice(FAMILIES), unique=True, default=list(FAMILIES)),
        }),
        "reference": Table({
            "velocity_steps": ListOf(Number(-1e3, 1e3), min_len=2),
            "step_duration": Number(0.0, 600.0, lo_open=True, unit="s"),
        }, default=None),
        "nominal": Table(V.schema(plant), default={}),
        "distribution": Table(V.schema(plant), default=None),
        "pid": any_table,
        "mpc": any_table,
        "budget": Table({
            "n_screen": Number(2, 1 << 20, integer=True, default=256),
            "seed": Number(0, 2**31 - 1, integer=True, default=0),
            "refine_rounds": Number(0, 20, integer=True, default=0),
            "refine_per_pick": Number(1, 1 << 16, integer=True, default=32),
            "refine_factor": Number(0.0, 1.0, lo_open=True, default=0.15),
        }, default={}),
        "constraints": Table({
            "rho_margin": Number(0.0, 1.0, default=cons.DEFAULT_RHO_MARGIN),
            "tension_floor": Number(None, None, default=cons.DEFAULT_TENSION_FLOOR),
            "allow_divergence": Flag(default=False),
        }, default={}),
    })


class _Any:
    default = None

    def check(self, value, path, source):
        return value


@dataclass(frozen=True)
class CompareSpec:
    """A validated compare spec (`load_spec`)."""

    path: Path
    compare: dict
    du_weights: tuple
    nominal: V.VariantSpec
    distribution: V.VariantSpec | None
    reference: dict  # pendulum only: velocity_steps, step_duration (empty: the default)
    families: dict  # family -> dict(space, static, groups, fixed)
    n_screen: int
    seed: int
    constraints: cons.Constraints
    digest: str
    refine: dict  # rounds, per_pick, factor (`refine_family`)

    @property
    def name(self) -> str:
        return self.path.stem


def _fail(source, where, got, expected):
    raise SpecError(source, where, repr(got), expected)


def _family(source, name, table, controller) -> dict:
    from jaxmpc.tuning.search_run import parse_family

    family = parse_family(source, name, table, controller)
    static = family["static"]
    return dict(family, groups=S.expand_groups(static) if static else ())


def load_spec(path) -> CompareSpec:
    """Parses and validates a compare spec completely (raises SpecError, a
    ValueError, naming `file: section.key`) before anything compiles."""
    path = Path(path)
    source = path.name
    text = path.read_text()
    tree = parse_toml(text, source)
    plant = plant_of(tree, source, "compare")
    v = schema(plant).check(tree, "", source)
    comp = v["compare"]
    if v["reference"] is not None and plant != "pendulum":
        _fail(source, "reference", tree["reference"], "no [reference] for the robot (its move "
              "is the paper's)")
    nominal = V.parse(v["nominal"], plant, source, "nominal")
    dist = (V.parse(v["distribution"], plant, source, "distribution")
            if v["distribution"] is not None else None)
    for where, vs in (("nominal", nominal), ("distribution", dist)):
        if vs is not None and vs.static_axes:
            _fail(source, f"{where}.grid", vs.static_axes, "no static axes here (the static "
                  "choices are the families' [pid.static] / [mpc.static])")
    fams = {}
    for fam in comp["families"]:
        if v[fam] is None:
            _fail(source, fam, None, f"a table [{fam}] (its search ranges)")
        fams[fam] = _family(source, fam, v[fam], fam)
    b = v["budget"]
    constraints = cons.Constraints(**v["constraints"])
    spec = CompareSpec(path, comp, tuple(float(x) for x in sorted(comp["du_weights"])),
                       nominal, dist, v["reference"] or {}, fams, int(b["n_screen"]),
                       int(b["seed"]), constraints,
                       hashlib.sha256(text.encode()).hexdigest()[:16],
                       dict(rounds=int(b["refine_rounds"]), per_pick=int(b["refine_per_pick"]),
                            factor=float(b["refine_factor"])))
    for fam in spec.families:  # every static group must make a valid LoopConfig
        for g in spec.families[fam]["groups"]:
            try:
                base_cfg(spec, fam).replace(**g)
            except ValueError as e:
                raise SpecError(source, f"{fam}.static", repr(g), str(e)) from None
    return spec


def base_cfg(spec: CompareSpec, family: str) -> ro.LoopConfig:
    c = spec.compare
    sets = [spec.nominal] + ([] if spec.distribution is None else [spec.distribution])
    return ro.LoopConfig(plant=c["plant"], task=c["task"], controller=family,
                         duration=float(c["duration"]), quantize=c["quantize"],
                         sensor_noise=any(vs.has_noise for vs in sets))


# ------------------------------------------------------------------ screening


def variants(spec: CompareSpec, family: str):
    """(batch, n_nominal, rows): the nominal variants then the distribution's, one batch
    (the same for both families: same payloads, model errors and noise keys)."""
    if spec.compare["dtype"] == "float64" and not jax.config.jax_enable_x64:
        jax.config.update("jax_enable_x64", True)
    dtype = jnp.dtype(spec.compare["dtype"])
    cfg = base_cfg(spec, family)

    def base_of(vs):
        base = ro.default_scenario(cfg, seed=vs.seed)
        if spec.reference:
            e = base.reference
            base = base._replace(reference=e.__class__(
                horizon_velocity=e.horizon_velocity,
                velocity_steps=jnp.asarray(spec.reference["velocity_steps"],
                                           e.velocity_steps.dtype),
                step_duration=jnp.asarray(spec.reference["step_duration"],
                                          e.step_duration.dtype)))
        return cast(base, dtype)

    nb, nrows = variants_from_spec(cfg, spec.nominal, base_of(spec.nominal))
    if spec.distribution is None:
        return nb, len(nrows), nrows
    db, drows = variants_from_spec(cfg, spec.distribution, base_of(spec.distribution))
    batch = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b]), nb, db)
    return batch, len(nrows), nrows + drows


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


class _Evaluator:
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
                  evaluator: _Evaluator | None = None) -> Screen:
    """Step 1: `per_group` Sobol candidates in each static group of `family`."""
    ev = evaluator or _Evaluator(spec, family, batch)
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


def _local(spec: CompareSpec, ev: _Evaluator, screen: Screen, group: dict, i: int, n: int,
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


def refine_family(spec: CompareSpec, screen: Screen, ev: _Evaluator, n_nominal: int,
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


# ------------------------------------------------------------------ fronts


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


# ------------------------------------------------------------------ driver


def run(spec_path, out_dir=None, *, force: bool = False, verbose: bool = True) -> dict:
    spec = load_spec(spec_path)  # validated before anything compiles
    out = Path(out_dir) if out_dir else Path("runs/compare") / spec.name
    summary_path = out / "summary.json"
    if summary_path.exists() and not force:
        old = json.loads(summary_path.read_text())
        if old.get("spec_digest") != spec.digest:
            raise FileExistsError(f"{out}: holds the results of another spec "
                                  f"({old.get('spec')}); use --force to overwrite")
        if verbose:
            print(f"{out}: cached result of this spec (use --force to rerun)")
            print("\n".join(old["verdict"]))
        return old
    t0 = time.perf_counter()
    kinds = ["nominal"] + (["cvar"] if spec.distribution is not None else [])
    screens, n_nom, cfgs, rows_v, screened = {}, None, {}, None, {}
    for fam in spec.families:
        batch, n_nom, rows_v = variants(spec, fam)
        cfgs[fam] = base_cfg(spec, fam)
        if verbose:
            print(f"compare {fam}: {len(spec.families[fam]['groups']) or 1} groups x "
                  f"{per_group(spec, fam)} candidates on {len(rows_v)} variants "
                  f"({n_nom} nominal)", flush=True)
        ev = _Evaluator(spec, fam, batch)
        screens[fam] = screen_family(spec, fam, batch, verbose, ev)
        screened[fam] = {k: front_data(spec, screens[fam], n_nom, k, cfgs[fam])["pick_objective"]
                         for k in kinds}
        screens[fam] = refine_family(spec, screens[fam], ev, n_nom, kinds, verbose)
    fronts = {k: {f: front_data(spec, screens[f], n_nom, k, cfgs[f]) for f in spec.families}
              for k in kinds}
    unit = "rad/s" if spec.compare["task"] == "velocity" else "rad"
    verdict, intervals = [], {}
    for k in kinds:
        fr = {f: (fronts[k][f]["du"][fronts[k][f]["nondominated"]],
                  fronts[k][f]["err"][fronts[k][f]["nondominated"]]) for f in spec.families}
        intervals[k] = dominance(fr)
        verdict.append(statement(intervals[k], "nominal" if k == "nominal" else
                                 f"CVaR_{spec.compare['alpha']:g}", unit))
    out.mkdir(parents=True, exist_ok=True)
    table = _write_tables(out, spec, screens, fronts, kinds)
    from jaxmpc.plots import compare as plot

    png = plot.fronts_figure(out / "fronts.png", spec, screens, fronts, kinds, unit)
    summary = dict(spec=str(spec.path), spec_digest=spec.digest, variants=rows_v,
                   n_nominal=n_nom, du_weights=list(spec.du_weights),
                   constraints=spec.constraints.describe(), n_screen=spec.n_screen,
                   duration=spec.compare["duration"], intervals=intervals, verdict=verdict,
                   feasible={k: {f: int(np.sum(fronts[k][f]["feasible"])) for f in spec.families}
                             for k in kinds},
                   infeasible_because={k: {f: _reasons(spec, screens[f], fronts[k][f])
                                           for f in spec.families} for k in kinds},
                   candidates={f: len(screens[f].params) for f in spec.families},
                   screened={f: screens[f].n_screened for f in spec.families},
                   evaluations={f: screens[f].evaluations for f in spec.families},
                   refine=spec.refine,
                   pick_objective={k: {f: dict(screened=screened[f][k],
                                               refined=fronts[k][f]["pick_objective"])
                                       for f in spec.families} for k in kinds},
                   wall_s={f: screens[f].wall_s for f in spec.families},
                   compile_s={f: screens[f].compile_s for f in spec.families},
                   total_s=time.perf_counter() - t0, png=str(png), table=str(out / "fronts.csv"),
                   jax_version=jax.__version__)
    summary_path.write_text(json.dumps(summary, indent=1, default=float))
    if verbose:
        print(table)
        for k in kinds:
            print(f"{k}: infeasible because (counts) {summary['infeasible_because'][k]}")
        print("\n".join(verdict))
        print(f"wrote {png}, {out / 'fronts.csv'}, {out / 'weighted.csv'}; "
              f"{summary['total_s']:.0f} s")
    return summary


def _reasons(spec, sc: Screen, fd: dict) -> dict:
    """How many candidates fail each constraint on the front's variants (a candidate
    may fail several)."""
    sl, c = fd["slice"], spec.constraints
    return dict(rho=int(np.sum(~(fd["rho"] <= c.rho_max))),
                tension=int(np.sum(np.min(sc.min_tension[:, sl], 1) < c.tension_floor)),
                diverged=int(np.sum(np.any(sc.diverged[:, sl], 1))),
                unsettled=int(np.sum(~np.all(sc.settled[:, sl], 1))),
                feasible=int(np.sum(fd["feasible"])), of=len(sc.params))


def _params_str(p: dict) -> str:
    return " ".join(f"{k}={v:.4g}" for k, v in sorted(p.items()))


def _write_tables(out: Path, spec, screens, fronts, kinds) -> str:
    cols = ["front", "family", "group", "params", "rms_du_A", "rms_error", "rho",
            "on_combined_front", "weights", "at_edge"]
    rows, wrows = [], []
    for k in kinds:
        all_pts = [(f, i) for f in spec.families for i in fronts[k][f]["nondominated"]]
        xs = np.array([fronts[k][f]["du"][i] for f, i in all_pts])
        ys = np.array([fronts[k][f]["err"][i] for f, i in all_pts])
        comb = set(nondominated(xs, ys).tolist()) if all_pts else set()
        for j, (f, i) in enumerate(all_pts):
            fd, sc = fronts[k][f], screens[f]
            ws = [w for w, p in zip(spec.du_weights, fd["picks"]) if p == i]
            rows.append(dict(front=k, family=f, group=sc.group[i], params=_params_str(sc.params[i]),
                             rms_du_A=fd["du"][i], rms_error=fd["err"][i], rho=fd["rho"][i],
                             on_combined_front=j in comb,
                             weights=" ".join(f"{w:g}" for w in ws), at_edge=sc.edges[i]))
        for f in spec.families:
            fd, sc = fronts[k][f], screens[f]
            for w, p, o in zip(spec.du_weights, fd["picks"], fd["pick_objective"]):
                wrows.append(dict(front=k, family=f, weight=w, objective=o,
                                  group=sc.group[p] if p >= 0 else "",
                                  params=_params_str(sc.params[p]) if p >= 0 else "",
                                  rms_du_A=fd["du"][p] if p >= 0 else math.nan,
                                  rms_error=fd["err"][p] if p >= 0 else math.nan,
                                  at_edge=sc.edges[p] if p >= 0 else ""))
    for name, rr, cc in (("fronts.csv", rows, cols),
                         ("weighted.csv", wrows, ["front", "family", "weight", "objective",
                                                  "group", "params", "rms_du_A", "rms_error",
                                                  "at_edge"])):
        with open(out / name, "w", newline="") as fh:
            w = csv.DictWriter(fh, cc)
            w.writeheader()
            w.writerows(rr)
    with open(out / "candidates.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        metrics = ("rms_du_A", "rms_error", "feasible", "rho", "min_tension_N", "diverged",
                   "settled")
        w.writerow(["family", "group", "params", "at_edge"] + [f"{k}_{m}" for k in kinds
                                                               for m in metrics])
        for f in spec.families:
            sc = screens[f]
            for i in range(len(sc.params)):
                cells = []
                for k in kinds:
                    sl = fronts[k][f]["slice"]
                    fd = fronts[k][f]
                    cells += [fd["du"][i], fd["err"][i], bool(fd["feasible"][i]), fd["rho"][i],
                              float(np.min(sc.min_tension[i, sl])),
                              bool(np.any(sc.diverged[i, sl])), bool(np.all(sc.settled[i, sl]))]
                w.writerow([f, sc.group[i], _params_str(sc.params[i]), sc.edges[i]] + cells)
    lines = ["| front | family | group | params | RMS du [A] | RMS error | combined front | "
             "weights | edge |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['front']} | {r['family']} | {r['group']} | {r['params']} | "
                     f"{r['rms_du_A']:.4g} | {r['rms_error']:.4g} | "
                     f"{'yes' if r['on_combined_front'] else ''} | {r['weights']} | "
                     f"{r['at_edge']} |")
    return "\n".join(lines)


def add_compare_arguments(p) -> None:
    p.add_argument("spec", help="compare spec, e.g. sweeps/compare_robot_position.toml")
    p.add_argument("--out", help="output folder (default: runs/compare/<spec name>)")
    p.add_argument("--force", action="store_true", help="overwrite an existing output")


def main_compare(args) -> int:
    run(args.spec, args.out, force=args.force)
    return 0


__all__ = ["CompareSpec", "dominance", "front_data", "load_spec", "nondominated", "run",
           "refine_family", "screen_family", "statement", "weighted_objectives"]
