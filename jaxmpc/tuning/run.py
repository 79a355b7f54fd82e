"""`jaxmpc tune SPEC`: validate, build the variants, tune, evaluate, write the outputs.

Everything is written into the output folder (default `runs/tune/<spec name>`):
tuned_gains.toml, loss_curve.png, heldout.csv, summary.json. A shipped gains file
(the spec's `[tune] install` path) is replaced only with `install=True`
(`--install`), never silently.
"""

from __future__ import annotations

import csv
import json
import shutil
import time
from pathlib import Path
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxmpc import rollout as rollout_mod
from jaxmpc.core.pytree import cast, concatenate
from jaxmpc.io.gains import Gains, write_gains
from jaxmpc.io.results import write_json
from jaxmpc.tuning.evaluate import (best_horizon, evaluate, evaluate_hp_grid,
                                    variants_from_spec)
from jaxmpc.tuning.optimize import TuneResult, tune
from jaxmpc.tuning.settings import LossWeights, Objective
from jaxmpc.tuning.spec import TuneSpec, load_spec


def result_gains(result: TuneResult, metadata: dict | None = None) -> Gains:
    """The `Gains` (modes included) of a tuning result, with its provenance."""
    setup = result.setup
    cfg = setup.cfg
    meta = dict(plant=cfg.plant, task=cfg.task, controller=cfg.controller,
                duration=cfg.duration, quantize=cfg.quantize, loss=setup.weights.describe(),
                objective=setup.objective.kind,
                alpha=setup.objective.alpha if setup.objective.kind == "cvar" else None,
                tuned=list(setup.layout.names), per_joint=setup.layout.per_joint,
                optimizer=str(setup.optimizer.name), learning_rate=result.learning_rate,
                schedule=setup.optimizer.schedule, seed=result.seed,
                steps=int(result.history.shape[0] - 1), starts=int(result.history.shape[1]),
                initial_loss=result.initial_loss, final_loss=result.loss,
                skipped_steps=int(np.sum(result.skipped_steps)),
                rejected_steps=int(np.sum(result.rejected_steps)),
                compile_s=result.compile_time, jax_version=jax.__version__)
    meta.update(metadata or {})
    pid_gains = {k: np.asarray(v, np.float64) for k, v in result.gains._asdict().items()}
    mpc = {} if result.hp is None else {"Hp": result.hp, "Hp_real": result.hp_real}
    return Gains(pid_gains, cfg.derivative, cfg.anti_windup, mpc, meta)


GAINS_HEADER = ("Tuned by jaxmpc (gradient descent through the closed loop).\n"
                "Read with jaxmpc.io.gains.read_gains(path).")


def _write_table(path: Path, rows: list[dict]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def format_table(rows: list[dict], columns: Sequence[str] | None = None) -> str:
    """A plain-text table of dict rows."""
    columns = list(columns or rows[0])

    def fmt(v):
        if isinstance(v, (float, np.floating)):
            return f"{float(v):.5g}"
        return str(v)

    cells = [[fmt(r.get(c, "")) for c in columns] for r in rows]
    widths = [max(len(c), *(len(row[i]) for row in cells)) for i, c in enumerate(columns)]
    line = lambda vals: "  ".join(v.rjust(w) for v, w in zip(vals, widths))  # noqa: E731
    return "\n".join([line(columns), line(["-" * w for w in widths])] + [line(r) for r in cells])


def _base(spec: TuneSpec, dtype):
    cfg = spec.cfg
    p = spec["parameters"]
    base = cast(rollout_mod.default_scenario(cfg, Hp=p["hp"], seed=spec.variants.seed), dtype)
    if spec.initial is not None:
        base = base._replace(pid=spec.initial.pid_gains(dtype))
    return base


def _mpc_comparison(spec, cfg, both, n_train, loss, objective):
    """The closed-form MPC at its best integer H_p on the tuning variants (a flagged
    variant never picks the winner: `best_horizon`), evaluated on every variant."""
    e = spec["evaluate"]
    hps = np.arange(e["hp_range"][0], e["hp_range"][1] + 1, dtype=np.float64)
    grid = evaluate_hp_grid(cfg.replace(controller="mpc"), both, hps, loss=loss)
    best_hp, ib, _ = best_horizon(hps, grid, n_train, objective)
    return best_hp, {k: v[ib] for k, v in grid.items()}


def run_tune_spec(spec_path: str | Path, out_dir: str | Path | None = None, force: bool = False,
                  verbose: bool = True, install: bool = False) -> dict:
    """Runs a tuning spec end to end and writes its outputs into `out_dir`.

    When out_dir already holds a summary of the same spec (same text), it is
    returned without running (summary["cached"]); a summary of another spec raises
    FileExistsError unless `force`. `install` also copies the gains to the spec's
    `[tune] install` path.

    Returns:
      the summary dict (paths, losses, gains, held-out table rows, timings).
    """
    spec = load_spec(spec_path)
    out_dir = Path(out_dir or Path("runs") / "tune" / spec.path.stem)
    if install and spec["tune"]["install"] is None:
        raise ValueError(f"{spec.path.name}: tune.install: got nothing; expected a path for "
                         "--install")
    summary_path = out_dir / "summary.json"
    if summary_path.exists() and not force:
        old = json.loads(summary_path.read_text())
        if old.get("spec_digest") == spec.digest:
            old["cached"] = True
            if install:
                old["installed"] = str(_install(spec, Path(old["gains_path"])))
            return old
        raise FileExistsError(f"{out_dir}: holds the results of another spec "
                              f"({old.get('spec')}); use force=True (--force) to overwrite")
    t = spec["tune"]
    if t["dtype"] == "float64" and not jax.config.jax_enable_x64:
        jax.config.update("jax_enable_x64", True)
    dtype = jnp.dtype(t["dtype"])
    cfg = spec.cfg
    p, o, h = spec["parameters"], spec["optimizer"], spec["hp_check"]
    base = _base(spec, dtype)
    train, train_rows = variants_from_spec(cfg, spec.variants, base)
    hold, hold_rows = variants_from_spec(cfg, spec.holdout, base)
    loss = LossWeights(**{k: (None if v is None else float(v)) for k, v in spec["loss"].items()})
    objective = Objective(spec["objective"]["kind"], float(spec["objective"]["alpha"]))

    def progress(it, values, best):
        if verbose and (it % max(1, o["steps"] // 10) == 0 or it == o["steps"]):
            print(f"  step {it:5d}  best objective so far {best:.6g}", flush=True)

    if verbose:
        print(f"tuning {cfg.plant}/{cfg.task}/{cfg.controller} on {len(train_rows)} variants, "
              f"{o['starts']} starts x {o['steps']} steps ({o['name']}, lr {o['learning_rate']})",
              flush=True)
    t0 = time.perf_counter()
    result = tune(cfg, train, tunable=p["tune"], per_joint=p["per_joint"], loss=loss,
                  objective=objective, optimizer=o["name"], learning_rate=float(o["learning_rate"]),
                  clip_norm=float(o["clip_norm"]) or None, optimizer_options=o["options"],
                  reject_factor=float(o["reject_factor"]), schedule=o["schedule"],
                  steps=o["steps"], starts=o["starts"], spread=float(o["spread"]), seed=o["seed"],
                  checkpoint=t["checkpoint"], hp_check=tuple(h["range"]),
                  hp_tie_rtol=float(h["tie_rtol"]), callback=progress)
    tune_time = time.perf_counter() - t0

    # Held-out evaluation: the starting and the tuned controller on train + held-out variants.
    both = concatenate(train, hold)
    n_train = len(train_rows)
    before = evaluate(cfg, both, gains=base.pid, loss=loss)
    after = evaluate(cfg, both, gains=result.gains, hp=result.hp, loss=loss)
    best_hp, mpc_eval = (None, None)
    if spec["evaluate"]["compare_mpc"]:
        best_hp, mpc_eval = _mpc_comparison(spec, cfg, both, n_train, loss, objective)
    rows = []
    for i, r in enumerate(train_rows + hold_rows):
        row = dict(set="tune" if i < n_train else "holdout", **{k: v for k, v in r.items()},
                   loss_start=float(before["loss"][i]), loss_tuned=float(after["loss"][i]),
                   rms_error_start=float(before["rms_error"][i]),
                   rms_error_tuned=float(after["rms_error"][i]),
                   max_error_tuned=float(after["max_error"][i]),
                   rms_current_tuned=float(after["rms_current"][i]),
                   min_tension_tuned=float(after["min_tension"][i]),
                   diverged_tuned=bool(after["diverged"][i]))
        if mpc_eval is not None:
            row.update(loss_mpc=float(mpc_eval["loss"][i]),
                       rms_error_mpc=float(mpc_eval["rms_error"][i]), mpc_hp=best_hp,
                       diverged_mpc=bool(mpc_eval["diverged"][i]),
                       flagged_mpc=bool(mpc_eval["flagged"][i]))
        rows.append(row)

    out_dir.mkdir(parents=True, exist_ok=True)
    meta = dict(spec=str(spec.path), spec_digest=spec.digest,
                holdout_loss_start=float(np.mean(before["loss"][n_train:])),
                holdout_loss_tuned=float(np.mean(after["loss"][n_train:])))
    gains_path = write_gains(out_dir / "tuned_gains.toml", result_gains(result, meta), GAINS_HEADER)
    from jaxmpc.plots.tuning import loss_curve

    loss_curve(out_dir / "loss_curve.png", result,
               f"{spec.path.name}: {cfg.plant} {cfg.task} {cfg.controller}, "
               f"{o['name']} lr {o['learning_rate']}, {o['starts']} starts")
    _write_table(out_dir / "heldout.csv", rows)
    summary = dict(
        spec=str(spec.path), spec_digest=spec.digest, cached=False,
        plant=cfg.plant, task=cfg.task, controller=cfg.controller,
        gains_path=str(gains_path), loss_curve=str(out_dir / "loss_curve.png"),
        table=str(out_dir / "heldout.csv"),
        initial_loss=result.initial_loss, final_loss=result.loss,
        final_losses=result.final_losses.tolist(), best_start=result.start,
        skipped_steps=result.skipped_steps.tolist(),
        rejected_steps=result.rejected_steps.tolist(), dropped_gradients=result.dropped_gradients,
        diverged_evaluations=result.diverged_evaluations,
        gains={k: np.asarray(v).tolist() for k, v in result.gains._asdict().items()},
        hp=result.hp, hp_real=result.hp_real,
        hp_check=None if result.hp_check is None else {
            k: (np.asarray(v).tolist() if isinstance(v, np.ndarray) else v)
            for k, v in result.hp_check.items()},
        holdout_loss_start=meta["holdout_loss_start"], holdout_loss_tuned=meta["holdout_loss_tuned"],
        holdout_loss_mpc=None if mpc_eval is None else float(np.mean(mpc_eval["loss"][n_train:])),
        mpc_best_hp=best_hp, checkpoint=t["checkpoint"],
        compile_s=result.compile_time, tune_s=tune_time, rows=rows)
    if install:
        summary["installed"] = str(_install(spec, gains_path))
    write_json(summary_path, summary)
    if verbose:
        cols = ["set", "variant", "loss_start", "loss_tuned", "rms_error_tuned",
                "diverged_tuned"] + (["loss_mpc", "rms_error_mpc"] if mpc_eval else [])
        print(format_table([r for r in rows if r["set"] == "holdout"] or rows, cols))
        print(f"objective {result.initial_loss:.6g} -> {result.loss:.6g}; held-out mean loss "
              f"{meta['holdout_loss_start']:.6g} -> {meta['holdout_loss_tuned']:.6g}"
              + (f" (MPC at H_p={best_hp:g}: {summary['holdout_loss_mpc']:.6g})" if mpc_eval
                 else ""))
        print(f"gains written to {summary.get('installed', gains_path)}")
    return summary


def _install(spec: TuneSpec, gains_path: Path) -> Path:
    """Copies the tuned gains over the spec's shipped file (`--install`)."""
    target = Path(spec["tune"]["install"])
    if not target.is_absolute():
        target = spec.path.parent / target
    target.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(gains_path, target)
    return target


def add_tune_arguments(parser) -> None:
    """Adds the arguments of `jaxmpc tune SPEC.toml` to an argparse parser."""
    parser.add_argument("spec", help="tuning spec TOML (see sweeps/tune_*.toml)")
    parser.add_argument("--out", "-o", default=None,
                        help="output folder (default: runs/tune/<spec name>)")
    parser.add_argument("--force", action="store_true",
                        help="overwrite an output folder that holds another spec's results, "
                             "or rerun the same spec")
    parser.add_argument("--install", action="store_true",
                        help="also copy the gains over the spec's [tune] install file "
                             "(a shipped gains file)")
    parser.add_argument("--quiet", "-q", action="store_true", help="print only the summary line")


def main_tune(args) -> int:
    """Runs `jaxmpc tune` from parsed arguments; returns the exit status."""
    from jaxmpc.tuning import search_run

    if search_run.has_search(args.spec):
        # A spec with [search]: Sobol screening of every static group, constrained
        # refinement, checks (jaxmpc.tuning.search).
        out = args.out or str(Path("runs") / "tune" / Path(args.spec).stem)
        search_run.run_search_spec(args.spec, out, install=args.install, force=args.force,
                                   verbose=not args.quiet)
        return 0
    summary = run_tune_spec(args.spec, args.out, force=args.force, verbose=not args.quiet,
                            install=args.install)
    if summary.get("cached"):
        print(f"{Path(summary['gains_path']).parent}: already holds this spec's results "
              "(use --force to rerun)")
    if args.quiet or summary.get("cached"):
        print(f"objective {summary['initial_loss']:.6g} -> {summary['final_loss']:.6g}; "
              f"gains in {summary.get('installed', summary['gains_path'])}")
    return 0


__all__ = ["add_tune_arguments", "format_table", "main_tune", "result_gains", "run_tune_spec"]
