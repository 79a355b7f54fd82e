"""`jaxmpc tune SPEC` for specs with a [search] table: screen, refine, check, write.

A search spec is a tuning spec (`jaxmpc.tuning.load_spec`: [tune], [loss],
[objective], [variants], [holdout]) plus:

    [search]                      # ranges of the screened parameters
    kp = [1.0, 3000.0]            # [lo, hi], log scale
    tau_f = {range = [1e-4, 0.05], scale = "log"}
    hp = {range = [1, 64], scale = "log"}     # MPC; lam = [1e-10, 1e-1] ...
    fixed = {kd = 0.0}            # parameters held (not searched)
    before = "paper/previous/tuned_pid_robot_position.toml"   # the baseline reported
    [search.static]               # static groups: every combination is one group
    derivative = ["error", "measurement"]
    anti_windup = ["clamp", "none"]
    [budget]                      # jaxmpc.search.Budget fields
    n_screen = 1024
    top_k = 4
    steps = 30
    seed = 0                      # the Sobol scrambling seed
    [constraints]                 # jaxmpc.constraints.Constraints fields
    rho_margin = 0.005
    tension_floor = 0.1

Output (never silently overwriting): everything goes to the output folder
(default runs/tune/<spec name>): tuned.toml, summary.json, screen_<group>.csv.
The spec's `tune.install` (a shipped file in sweeps/paper/) is written only with
`install=True` (`jaxmpc tune SPEC --install`).

Reproducibility. The Sobol points are drawn from a seeded scrambled generator,
the variants from PRNGKey(seed), and every compiled call has fixed shapes, so
a rerun on the same machine, jax version and thread count reproduces the file
bit for bit (tested on the pendulum spec). Across platforms, XLA's reductions
(the sums over steps, the vmapped sums over variants) may be ordered
differently; through the quantised encoders such rounding differences flip
encoder counts, and the gradient refinement (chaotic: the loss is piecewise
constant between count flips, with the straight-through gradient) may then
follow a different path. `REPRO_RTOL` is the tolerance recorded in every file
for the loss of a rerun on another platform.
"""

from __future__ import annotations

import csv
import json
import math
import platform
import shutil
import tomllib
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxmpc import rollout as ro
from jaxmpc.core.pytree import cast
from jaxmpc.io.gains import read_gains
from jaxmpc.io.schema import (Choice, Either, Flag, ListOf, Number, SpecError, Table,
                              did_you_mean, validate)
from jaxmpc.io.toml import dump_toml, parse_toml
from jaxmpc.tuning import constraints as cons
from jaxmpc.tuning import search as S
from jaxmpc.tuning.evaluate import variants_from_spec
from jaxmpc.tuning.settings import LossWeights, Objective
from jaxmpc.tuning.spec import parse_spec

REPRO_RTOL = 0.05
"""Relative loss tolerance for a rerun on another platform (see the module docstring)."""

SECTIONS = ("search", "budget", "constraints")


BUDGET_SCHEMA = Table({
    "n_screen": Number(1, 2**22, integer=True, default=1024),
    "top_k": Number(0, 4096, integer=True, default=4),
    "refine_groups": Number(0, 4096, integer=True, default=2),
    "steps": Number(0, 100_000, integer=True, default=30),
    "learning_rate": Number(0.0, 100.0, lo_open=True, default=0.1),
    "clip_norm": Number(0.0, None, default=1.0),
    "schedule": Choice(("cosine", "constant"), default="cosine"),
    "local_rounds": Number(0, 64, integer=True, default=3),
    "local_factor": Number(0.0, 1.0, lo_open=True, default=0.15),
    "rho_check": Either((Choice(("all",)), Number(1, 2**22, integer=True)), default="all"),
    "local": Choice(S.LOCAL_SEARCHES, default="box"),
    "local_population": Number(2, 4096, integer=True, default=16),
    "local_starts": Number(1, 4096, integer=True, default=4),
    "seed": Number(0, 2**31 - 1, integer=True, default=0),
}, default={})
"""The [budget] table (`problem.Budget`'s fields, and the Sobol seed)."""

CONSTRAINTS_SCHEMA = Table({
    "rho_margin": Number(0.0, 1.0, hi_open=True, default=cons.DEFAULT_RHO_MARGIN),
    "tension_floor": Number(None, None, unit="N", default=cons.DEFAULT_TENSION_FLOOR),
    "tension_margin": Number(0.0, None, unit="N", default=0.0),
    "holdout": Flag(default=False),
    "allow_divergence": Flag(default=False),
    "check_rho": Flag(default=True),
}, default={})
"""The [constraints] table (`constraints.Constraints`)."""


def _fail(source, where, got, expected):
    raise SpecError(source, where, repr(got), expected)


def parse_range(source: str, where: str, v) -> S.Range:
    """A search range: [lo, hi] (log scale) or {range = [lo, hi], scale, integer}."""
    scale, integer = "log", False
    if isinstance(v, dict):
        table = Table({"range": ListOf(Number(), min_len=2, max_len=2),
                       "scale": Choice(("log", "linear"), default="log"),
                       "integer": Flag(default=False)}).check(v, where, source)
        v, scale, integer = table["range"], table["scale"], table["integer"]
    if (not isinstance(v, list) or len(v) != 2
            or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)):
        _fail(source, where, v, "[lo, hi] (numbers) or {range = [lo, hi], scale = ...}")
    try:
        return S.Range(float(v[0]), float(v[1]), scale == "log", bool(integer))
    except ValueError as e:
        _fail(source, where, v, str(e).split("expected ")[-1])


def parse_family(source: str, where: str, table, controller: str) -> dict:
    """The ranges, static choices and fixed values of one controller family's table
    ([search] of a tuning spec, a family of a compare spec): dict(space, static, fixed).
    Keys: a parameter name (a range), `static` (lists of choices), `fixed` (values)."""
    if not isinstance(table, dict):
        _fail(source, where, table, "a table of ranges")
    allowed = S.PID_PARAMS if controller == "pid" else S.MPC_PARAMS
    static_allowed = S.PID_STATIC if controller == "pid" else S.MPC_STATIC
    space, fixed, static = {}, {}, {}
    for k, v in table.items():
        if k == "static":
            if not isinstance(v, dict):
                _fail(source, f"{where}.static", v, "a table of choices")
            for sk, sv in v.items():
                if sk not in static_allowed:
                    _fail(source, f"{where}.static.{sk}", sk, f"one of {static_allowed}"
                          + did_you_mean(sk, static_allowed))
                if not isinstance(sv, list) or not sv:
                    _fail(source, f"{where}.static.{sk}", sv, "a non-empty list of choices")
                static[sk] = sv
        elif k == "fixed":
            if not isinstance(v, dict):
                _fail(source, f"{where}.fixed", v, "a table {name = value}")
            for fk, fv in v.items():
                if fk not in allowed:
                    _fail(source, f"{where}.fixed.{fk}", fk, f"one of {allowed}"
                          + did_you_mean(fk, allowed))
                fixed[fk] = float(Number().check(fv, f"{where}.fixed.{fk}", source))
        else:
            if k not in allowed:
                _fail(source, f"{where}.{k}", k, f"a parameter from {allowed}, 'static' or "
                      "'fixed'" + did_you_mean(k, [*allowed, "static", "fixed"]))
            space[k] = parse_range(source, f"{where}.{k}", v)
    if not space:
        _fail(source, where, table, f"at least one range of {allowed}")
    return dict(space=space, static=static, fixed=fixed)


def load_search_spec(path) -> dict:
    """Parses and validates a search spec; returns dict(spec (tuning.TuneSpec of
    the rest), space, static, fixed, budget (S.Budget), seed, constraints)."""
    path = Path(path)
    text = path.read_text()
    source = path.name
    tree = parse_toml(text, source)
    extra = {k: tree.pop(k) for k in SECTIONS if k in tree}
    if "search" not in extra:
        _fail(source, "search", "nothing (the table is missing)", "a [search] table of ranges")
    controller = tree.get("tune", {}).get("controller", "pid")
    search = dict(extra["search"]) if isinstance(extra["search"], dict) else extra["search"]
    before = None
    if isinstance(search, dict) and "before" in search:
        v = search.pop("before")
        if not isinstance(v, str) or not v.endswith(".toml"):
            _fail(source, "search.before", v, "a path to a gains .toml (relative to the spec)")
        before = Path(v) if Path(v).is_absolute() else path.parent / v
        if not before.exists():
            _fail(source, "search.before", v, "an existing file")
    family = parse_family(source, "search", search, controller)
    space, static, fixed = family["space"], family["static"], family["fixed"]
    b = validate({"budget": extra.get("budget", {})}, Table({"budget": BUDGET_SCHEMA}),
                 source)["budget"]
    seed = int(b.pop("seed"))
    budget = S.Budget(**b)
    c = validate({"constraints": extra.get("constraints", {})},
                 Table({"constraints": CONSTRAINTS_SCHEMA}), source)["constraints"]
    constraints = cons.Constraints(**c)
    spec = parse_spec(tree, path, text)  # the rest: the tuning spec's schema (one validator)
    groups = S.expand_groups(static) if static else ()
    for g in groups:
        try:
            spec.cfg.replace(**g)
        except ValueError as e:
            raise SpecError(source, "search.static", repr(g), str(e)) from None
    return dict(spec=spec, space=space, static=static, groups=groups, fixed=fixed, before=before,
                budget=budget, seed=seed, constraints=constraints, text=text)


def has_search(path) -> bool:
    try:
        return "search" in tomllib.loads(Path(path).read_text())
    except (OSError, tomllib.TOMLDecodeError):
        return False


def build_problem(s: dict) -> tuple[S.Problem, list]:
    spec = s["spec"]
    t = spec["tune"]
    if t["dtype"] == "float64" and not jax.config.jax_enable_x64:
        jax.config.update("jax_enable_x64", True)
    dtype = jnp.dtype(t["dtype"])
    cfg = spec.cfg
    base = cast(ro.default_scenario(cfg, seed=spec.variants.seed), dtype)
    batch, rows = variants_from_spec(cfg, spec.variants, base)
    holdout = None
    if s["constraints"].holdout:
        holdout, _ = variants_from_spec(cfg, spec.holdout, base)
    loss = LossWeights(**{k: (None if v is None else float(v)) for k, v in spec["loss"].items()})
    objective = Objective(spec["objective"]["kind"], float(spec["objective"]["alpha"]))
    problem = S.Problem(cfg, batch, s["space"], s["groups"], loss, objective,
                        s["constraints"], s["fixed"], holdout)
    return problem, rows


def _initial(s: dict, problem: S.Problem):
    """The 'before' of the report: the gains file named by `[search] before`
    (fixed, so a rerun reproduces the file), else STARTING_GAINS / the paper's
    horizon under the closed-form linear law."""
    cfg = problem.cfg
    path = s.get("before")
    if cfg.controller == "pid":
        if path is not None and path.exists():
            params, group = candidate_from_file(cfg, path)
            return params, group, f"{path.parent.name}/{path.name}"
        kp, ki, kd = ro.STARTING_GAINS[(cfg.plant, cfg.task)]
        return dict(kp=kp, ki=ki, kd=kd, tau_f=0.0, kb=0.0), {}, "STARTING_GAINS"
    sc = ro.default_scenario(cfg)
    return dict(hp=float(sc.mpc.Hp)), {}, "paper H_p, closed form, linear, prediction"


def candidate_from_gains(cfg, gains) -> tuple[dict, dict]:
    """(params, static group) of a gains file, as `search` names them: the inverse
    of the gains table `write_result` writes (PID kp..kb and its modes; MPC hp, lam
    and its H_c, reference and d-estimator)."""
    group = dict(gains.loop_modes)
    if cfg.controller == "pid":
        return {k: np.asarray(v).tolist() for k, v in gains.pid.items()}, group
    m = gains.mpc
    group.setdefault("Hc", None)  # no Hc: the closed forms
    params = {"hp": float(m.get("Hp_real", m["Hp"]))}
    if group["Hc"] is not None:
        params["lam"] = float(m.get("lam", 0.0))
    return params, group


def candidate_from_file(cfg, path) -> tuple[dict, dict]:
    """`candidate_from_gains` of the gains file at `path` (keys another controller's
    file may carry are ignored)."""
    return candidate_from_gains(cfg, read_gains(path, cfg.n_joints, ignore_unknown=True))


def _toml_params(cfg, group, params, fixed):
    n = cfg.n_joints
    if cfg.controller == "pid":
        vals = {"tau_f": 0.0, "kb": 0.0, **fixed, **params}
        table = {k: np.broadcast_to(np.asarray(vals[k], np.float64), (n,)).tolist()
                 for k in ("kp", "ki", "kd", "tau_f", "kb")}
        g = cfg.replace(**group)
        table.update(derivative=g.derivative, anti_windup=g.anti_windup)
        return {"pid": table}
    g = cfg.replace(**group)
    vals = {**fixed, **params}
    table = dict(Hp=float(vals["hp"]), lam=float(vals.get("lam", 0.0)),
                 Hc=None if g.Hc is None else int(g.Hc), reference=g.reference,
                 disturbance=g.disturbance)  # no Hc: the closed-form laws
    return {"mpc": table}


def write_result(path, s: dict, problem: S.Problem, res: S.SearchResult, meta: dict) -> Path:
    """The tuned controller as TOML: [pid] or [mpc], [constraints], [criterion],
    [budget], [search] (per-group screening bests), [metadata]."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cfg = problem.cfg
    best, ch = res.best, res.check
    tables = _toml_params(cfg, best.group, best.params, problem.fixed)
    c = problem.constraints
    tables["metadata.constraints"] = dict(
        rho=ch.rho, rho_max=c.rho_max, rho_margin=c.rho_margin,
        min_tension=float(np.min(ch.min_tension)) if cfg.plant == "cable_robot" else None,
        tension_floor=c.tension_floor if cfg.plant == "cable_robot" else None,
        diverged_variants=int(np.sum(ch.diverged)), feasible=ch.feasible,
        edges=", ".join(f"{k}:{v}" for k, v in sorted(res.edges.items())) or "none")
    if c.tension_margin or c.holdout:  # recorded only where used: older files stay as they were
        robot = cfg.plant == "cable_robot"
        tables["metadata.constraints"].update(
            tension_margin=c.tension_margin if robot else None,
            tuning_tension_floor=c.tuning_tension_floor if robot else None,
            holdout_variants=problem.n_holdout,
            holdout_min_tension=(float(np.min(ch.holdout_min_tension))
                                 if robot and problem.n_holdout else None),
            holdout_diverged_variants=int(np.sum(ch.holdout_diverged)))
    tables["metadata.criterion"] = dict(
        loss=ch.objective, loss_description=problem.loss.describe(),
        objective=problem.objective.kind, duration=cfg.duration, quantize=cfg.quantize,
        variants=problem.n_variants, end_speed=ch.end_speed, end_error=ch.end_error,
        settled_at_window_end=ch.settled,
        **({"holdout_loss": ch.holdout_objective} if problem.n_holdout else {}),
        loss_before=None if res.initial is None else res.initial.objective,
        rho_before=None if res.initial is None else res.initial.rho,
        min_tension_before=(None if res.initial is None or cfg.plant != "cable_robot"
                            else float(np.min(res.initial.min_tension))),
        before=meta.get("initial_source"))
    if res.hp_neighbours:
        tables["metadata.criterion"]["hp_neighbours"] = json.dumps(
            {str(k): float(v) for k, v in res.hp_neighbours.items()})
    b = res.budget
    tables["metadata.budget"] = dict(
        rollouts=b["rollouts"], gradient_evaluations=b["gradient_evaluations"],
        screen_candidates=b["screen_candidates"], groups=b["groups"],
        wall_s_without_compile=round(b["wall_s_without_compile"], 1),
        compile_s=round(b["compile_s"], 1), wall_s_total=round(b["wall_s_total"], 1),
        n_screen=s["budget"].n_screen, top_k=s["budget"].top_k,
        refine_groups=s["budget"].refine_groups, steps=s["budget"].steps,
        learning_rate=s["budget"].learning_rate, local_rounds=s["budget"].local_rounds,
        local=s["budget"].local, local_population=s["budget"].local_population,
        # local_starts only where it is used: a rerun of a spec with another local phase
        # writes the same metadata keys as its shipped file.
        **({"local_starts": s["budget"].local_starts} if s["budget"].local == "cmaes_starts" else {}),
        rho_check=str(s["budget"].rho_check), seed=s["seed"])
    # Best feasible screened objective per static group (quoted keys: they hold '=' and ',').
    tables["metadata.search"] = {json.dumps(r["group"]): float(r["best_objective"]) for r in res.groups}
    meta_table = dict(
        plant=cfg.plant, task=cfg.task, controller=cfg.controller, source=best.source,
        group=S.group_name(best.group), spec=meta["spec"], spec_digest=meta["spec_digest"],
        jax_version=jax.__version__, platform=platform.platform(),
        machine=platform.machine(), repro_rtol=REPRO_RTOL,
        repro_note="bit for bit on the same platform; else loss within repro_rtol "
                   "(XLA reduction order, quantiser flips, chaotic refinement)")
    header = ("Tuned by jaxmpc.search (Sobol screening of every static group, gradient\n"
              "refinement, constraints checked at the end). Wall times vary run to run; the\n"
              "gains and losses are reproducible (see [metadata]).")
    # [metadata] first, its sub-tables after it (TOML nesting).
    ordered = {k: v for k, v in tables.items() if not k.startswith("metadata")}
    ordered["metadata"] = meta_table
    ordered.update({k: v for k, v in tables.items() if k.startswith("metadata.")})
    text = dump_toml(ordered, header)
    path.write_text(text)
    return path


def _strip_times(text: str) -> str:
    return "\n".join(l for l in text.splitlines()
                     if not l.split("=")[0].strip() in ("wall_s_without_compile", "compile_s",
                                                         "wall_s_total", "spec"))


def _install(spec, tuned: Path) -> str | None:
    """Copies a tuned.toml to the spec's tune.install (relative to the spec)."""
    out = spec["tune"]["install"]
    if not out:
        return None
    target = Path(out) if Path(out).is_absolute() else spec.path.parent / out
    target.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(tuned, target)
    return str(target)


def run_search_spec(spec_path, out_dir, *, install: bool = False, force: bool = False,
                    verbose: bool = True) -> dict:
    """Runs a search spec; writes into out_dir; installs into tune.install only
    with install=True. Returns the summary dict."""
    s = load_search_spec(spec_path)
    spec = s["spec"]
    out_dir = Path(out_dir)
    summary_path = out_dir / "summary.json"
    if summary_path.exists() and not force:
        old = json.loads(summary_path.read_text())
        if old.get("spec_digest") == spec.digest:
            old["cached"] = True
            if install:  # install the folder's result of this very spec (no rerun)
                old["installed"] = _install(spec, Path(old["tuned"]))
                if verbose:
                    print(f"{out_dir}: cached result of this spec; installed as "
                          f"{old['installed']}")
            return old
        raise FileExistsError(f"{out_dir}: holds the results of another spec "
                              f"({old.get('spec')}); use --force to overwrite")
    problem, rows = build_problem(s)
    init, init_group, init_source = _initial(s, problem)
    if verbose:
        cfg = problem.cfg
        print(f"search {cfg.plant}/{cfg.task}/{cfg.controller}: {len(problem.all_groups())} "
              f"groups x {s['budget'].n_screen} candidates on {problem.n_variants} variants",
              flush=True)
    res = S.search(problem, s["budget"], seed=s["seed"], initial=init,
                   initial_group=init_group, verbose=verbose)
    out_dir.mkdir(parents=True, exist_ok=True)
    meta = dict(spec=str(spec.path), spec_digest=spec.digest, initial_source=init_source)
    tuned = write_result(out_dir / "tuned.toml", s, problem, res, meta)
    for name, sr in res.screens.items():
        safe = name.replace("=", "-").replace(",", "_")
        with open(out_dir / f"screen_{safe}.csv", "w", newline="") as f:
            w = csv.writer(f)
            keys = sorted(sr.params)
            w.writerow(keys + ["objective", "rho", "min_tension", "diverged", "feasible"])
            for i in range(sr.objective.shape[0]):
                w.writerow([sr.params[k][i] for k in keys] + [
                    sr.objective[i], sr.rho[i], float(np.min(sr.min_tension[i])),
                    bool(np.any(sr.diverged[i])), bool(sr.feasible[i])])
    installed = _install(spec, tuned) if install else None
    summary = dict(
        spec=str(spec.path), spec_digest=spec.digest, cached=False, tuned=str(tuned),
        installed=installed, best=dict(group=res.best.group, params=res.best.params,
                                       source=res.best.source),
        loss=res.check.objective, rho=res.check.rho,
        min_tension=float(np.min(res.check.min_tension)), feasible=res.check.feasible,
        settled=res.check.settled, end_speed=res.check.end_speed,
        end_error=res.check.end_error, edges=res.edges,
        initial=None if res.initial is None else dict(
            source=init_source, loss=res.initial.objective, rho=res.initial.rho,
            min_tension=float(np.min(res.initial.min_tension)),
            feasible=res.initial.feasible),
        groups=res.groups, budget=res.budget)
    if problem.n_holdout:
        summary["holdout"] = dict(variants=problem.n_holdout, loss=res.check.holdout_objective,
                                  min_tension=float(np.min(res.check.holdout_min_tension)),
                                  diverged=int(np.sum(res.check.holdout_diverged)))
    summary_path.write_text(json.dumps(summary, indent=1, default=float))
    if verbose:
        b = res.budget
        print(f"loss {summary['initial']['loss'] if summary['initial'] else float('nan'):.6g} "
              f"({init_source}) -> {summary['loss']:.6g}; rho {summary['rho']:.5f}; "
              f"min tension {summary['min_tension']:.4g}; settled {summary['settled']}; "
              f"edges {res.edges or 'none'}")
        if problem.n_holdout:
            h = summary["holdout"]
            print(f"held out ({h['variants']} variants, never searched on): loss {h['loss']:.6g}; "
                  f"min tension {h['min_tension']:.4g}; diverged {h['diverged']}")
        print(f"budget: {b['rollouts']} rollouts, {b['gradient_evaluations']} gradient "
              f"evaluations, {b['wall_s_without_compile']:.1f} s + {b['compile_s']:.1f} s "
              f"compile ({b['wall_s_total']:.1f} s total)")
        print(f"written to {tuned}" + (f"; installed as {installed}" if installed else
                                       " (shipped file untouched; --install replaces it)"))
    return summary


def same_result(a, b, rtol: float = 0.0) -> bool:
    """Whether two tuned.toml files agree (times ignored): bit for bit with
    rtol = 0, else every number within rtol."""
    ta, tb = _strip_times(Path(a).read_text()), _strip_times(Path(b).read_text())
    if rtol == 0:
        return ta == tb
    A, B = tomllib.loads(ta), tomllib.loads(tb)
    ok = True
    def sec_of(tree, sec):
        return tree.get("metadata", {}).get(sec, {}) if sec == "criterion" else tree.get(sec, {})

    for sec in ("pid", "mpc", "criterion"):
        for k, v in sec_of(A, sec).items():
            w = sec_of(B, sec).get(k)
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                ok &= isinstance(w, (int, float)) and math.isclose(v, w, rel_tol=rtol, abs_tol=1e-12)
            elif isinstance(v, list):
                ok &= isinstance(w, list) and np.allclose(v, w, rtol=rtol)
    return bool(ok)


__all__ = ["REPRO_RTOL", "build_problem", "candidate_from_file", "candidate_from_gains",
           "has_search", "load_search_spec", "run_search_spec", "same_result", "write_result"]
