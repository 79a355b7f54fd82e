"""`jaxmpc compare SPEC`: screen and refine both families, trace their fronts, write
fronts.png, the CSV tables and summary.json, and print the verdict."""

from __future__ import annotations

import csv
import json
import math
import time
from pathlib import Path

import jax
import numpy as np

from jaxmpc.compare.fronts import dominance, front_data, nondominated, statement
from jaxmpc.compare.search import Evaluator, Screen, per_group, refine_family, screen_family
from jaxmpc.compare.spec import base_cfg, load_spec, variants


def run(spec_path, out_dir=None, *, force: bool = False, verbose: bool = True) -> dict:
    """Screens and refines every family of the spec, traces its fronts and writes
    fronts.png, fronts.csv, weighted.csv, candidates.csv and summary.json into `out_dir`
    (default runs/compare/<spec name>). A folder holding this spec's results is returned
    as it is unless `force`.

    Returns:
      the summary (as written to summary.json): verdict, intervals, feasible counts,
      budgets and times per family.
    Raises:
      SpecError: a bad spec (before anything compiles). FileExistsError: `out_dir` holds
      another spec's results and `force` is not set.
    """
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
        ev = Evaluator(spec, fam, batch)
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
