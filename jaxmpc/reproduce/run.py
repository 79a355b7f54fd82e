"""`jaxmpc reproduce`: the driver that runs every paper experiment and writes the
figures and tables, and its command-line options."""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp

from jaxmpc.reproduce.experiments import run_experiment
from jaxmpc.reproduce.findings import findings
from jaxmpc.reproduce.report import experiment_rows, format_table, json_safe, machine, write_csv
from jaxmpc.reproduce.spec import DEFAULT_SPECS_DIR, load_specs
from jaxmpc.reproduce.timing import time_control_steps

GAINS_SOURCES = ("auto", "grid")


def _figures(results: list[dict], found: list[dict], out: Path) -> list[Path]:
    """Figs. 2, 4, 5 and 6 from the results of the three specs (in SPEC_FILES order)."""
    from jaxmpc.plots.reproduce import plot_overshoot, plot_pendulum, plot_robot

    pend, vel, pos = results
    f1 = next((f for f in found if f["finding"].startswith("(1)")), None)
    fits = None
    if f1 is not None:
        fits = {"pid": f1["numbers"]["amplitude_pid"], "mpc": f1["numbers"]["amplitude_mpc"]}
    files = []
    for name, fn in (("fig2_pendulum.png", lambda p: plot_pendulum(pend, p, fits)),
                     ("fig4_robot_velocity.png", lambda p: plot_robot(
                         vel, p, "Fig. 4 (simulated): cable robot, velocity control", "rad/s")),
                     ("fig5_robot_position.png", lambda p: plot_robot(
                         pos, p, "Fig. 5 (simulated): cable robot, position control", "rad")),
                     ("fig6_pid_overshoot.png", lambda p: plot_overshoot(pos, p))):
        fn(out / name)
        files.append(out / name)
    return files


def reproduce(out: str | Path = "results/paper", *, quick: bool = False,
              specs_dir: str | Path = DEFAULT_SPECS_DIR, gains: str = "auto",
              timing_calls: int | None = None, command: str = "jaxmpc reproduce",
              log=print) -> dict:
    """Runs every paper experiment and writes the figures and tables to `out`.

    Args:
      out: output folder (created).
      quick: short smoke version (each spec's [quick] duration and grid, fast
        compile, few timing calls).
      specs_dir: folder holding the three experiment specs.
      gains: "auto" (tuned file if present, else grid search) or "grid".
      timing_calls: calls per Table I timing (default 3000, quick 100).
    Returns:
      {"rows", "timing", "findings", "files", "text"}.
    """
    if gains not in GAINS_SOURCES:
        raise ValueError(f"gains: got {gains!r}; expected one of {GAINS_SOURCES}")
    t_start = time.perf_counter()
    specs = load_specs(specs_dir)  # all validated before anything compiles
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    results = []
    for s in specs:
        log(f"== {s.figure} {s.name}: {s.plant} {s.task}, "
            f"{s.quick_duration if quick else s.duration:g} s")
        results.append(run_experiment(s, quick=quick, gains=gains, log=log))
    found = findings(results)
    files = _figures(results, found, out)
    _, vel, pos = results

    log("== Table I: control-step latency")
    calls = timing_calls if timing_calls is not None else (100 if quick else 3000)
    timing = time_control_steps(calls=calls, warmup=max(10, calls // 10), gains_pos=pos["gains"],
                                Hp_vel=vel["spec"].Hp, Hp_pos=pos["spec"].Hp, fast=quick)

    rows = experiment_rows(results)
    meta = {"command": command, "machine": machine(), "jax": jax.__version__,
            "backend": jax.default_backend(), "dtype": str(jnp.result_type(float)),
            "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
            "wall_s": time.perf_counter() - t_start, "quick": quick}
    text = format_table(rows, timing, found, meta)
    (out / "table.md").write_text(text)
    write_csv(out / "experiments.csv", rows)
    write_csv(out / "timing.csv", timing)
    summary = {"meta": meta, "experiments": rows, "timing": timing, "findings": found,
               "gains": {r["spec"].name: r["gains"] for r in results},
               "specs": {r["spec"].name: dataclasses.asdict(r["spec"]) for r in results}}
    (out / "summary.json").write_text(json.dumps(json_safe(summary), indent=2))
    files += [out / "table.md", out / "experiments.csv", out / "timing.csv", out / "summary.json"]
    log(text)
    for f in files:
        log(f"wrote {f}")
    return {"rows": rows, "timing": timing, "findings": found, "files": files, "text": text}


def add_reproduce_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Adds the `jaxmpc reproduce` options to `parser`."""
    parser.add_argument("--out", default="results/paper",
                        help="output folder for figures and tables (default: results/paper)")
    parser.add_argument("--quick", action="store_true",
                        help="short smoke version (each spec's [quick] settings)")
    parser.add_argument("--specs", default=str(DEFAULT_SPECS_DIR),
                        help="folder of the experiment specs (default: sweeps/paper)")
    parser.add_argument("--gains", choices=GAINS_SOURCES, default="auto",
                        help="PID gains: 'auto' = tuned file if present, else grid search; "
                             "'grid' = always grid search")
    parser.add_argument("--timing-calls", type=int, default=None,
                        help="calls per Table I timing (default 3000; quick 100)")
    parser.add_argument("--x64", action="store_true",
                        help="run in float64, the tuning criterion's precision (default float32)")
    return parser


def main_reproduce(args: argparse.Namespace) -> int:
    """Entry point of `jaxmpc reproduce`."""
    cmd = "jaxmpc reproduce" + (" --quick" if args.quick else "") + f" --out {args.out}"
    if args.gains != "auto":
        cmd += f" --gains {args.gains}"
    if args.x64:
        jax.config.update("jax_enable_x64", True)
        cmd += " --x64"
    reproduce(args.out, quick=args.quick, specs_dir=args.specs, gains=args.gains,
              timing_calls=args.timing_calls, command=cmd)
    return 0


__all__ = ["GAINS_SOURCES", "add_reproduce_arguments", "main_reproduce", "reproduce"]
