"""`jaxmpc stability SPEC`: the command-line driver and its files.

Writes OUT/<name>_stability/: stability.parquet (+ .csv), stability_map_<axis>.png,
axes.csv / axes.md (rho per controller and axis value) and summary.json; with
--validate also validation.parquet and agreement.csv / agreement.md (confusion
tables for both witnesses of instability), and with --kick growth.md (the
simulated growth rate of a kicked hold against rho).
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import jax
import numpy as np

from jaxmpc.io.results import output_dir
from jaxmpc.stability.map import stability_map
from jaxmpc.stability.spec import (FIXED_POINTS, VALIDATION_MODES, ValidationConfig,
                                   load_stability_spec, settings)
from jaxmpc.stability.validate import agreement_table, growth_table, validate

NOT_FIXED = 1e-2
"""A nominal point whose one-step residual exceeds this [tangent units] is
reported as not a fixed point: far above the rounding of an exact hold
(~1e-11 in float64; float32 Newton stalls near 1e-3); an unmodelled 1 kg
payload on the robot's position MPC gives 1.2."""
STABLE_MARGIN = 0.995
"""The tuning constraint rho <= 0.995 (sweeps/tune_robot_position*.toml), reported
beside rho < 1 in the axis table."""


def markdown(df, digits: int = 3) -> str:
    """A DataFrame as a Markdown table (floats to `digits` decimals)."""
    cols = list(df.columns)
    fmt = lambda v: f"{v:.{digits}f}" if isinstance(v, float) else str(v)  # noqa: E731
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(fmt(v) for v in row) + " |" for row in df.itertuples(index=False)]
    return "\n".join(lines)


def map_summary(df) -> str:
    """Per controller: the spectral-radius range, the unstable count and, per
    H_p, whether some variant is predicted unstable."""
    lines = []
    for ctrl, g in df.groupby("controller", sort=True):
        lines.append(f"{ctrl}: {len(g)} variants, rho in [{g['rho'].min():.4f}, "
                     f"{g['rho'].max():.4f}], predicted unstable: "
                     f"{int(g['predicted_unstable'].sum())}")
        if "Hp" in g.columns and ctrl == "mpc":
            by = g.groupby("Hp")["rho"].agg(["min", "max"])
            unstable = by.index[by["max"] > 1].to_numpy()
            lines.append(f"   H_p with some unstable variant: {unstable.tolist()}")
        off = g[(g["fixed_point"] == "nominal") & (g["residual"] > NOT_FIXED)]
        if len(off):
            lines.append(f"   {len(off)} variants linearised off their fixed point (residual up "
                         f"to {off['residual'].max():.3g}: an unmodelled load, say); "
                         "fixed_point = 'newton' linearises at the offset hold")
    return "\n".join(lines)


def axis_table(df, axes: list[str]):
    """One row per (controller, axis, value): how many variants, min and max
    rho over the other axes, and the fractions with rho <= STABLE_MARGIN and
    rho < 1 (nan counts as neither)."""
    import pandas as pd

    rows = []
    for ctrl, g in df.groupby("controller", sort=True):
        for axis in axes:
            for value, h in g.groupby(axis, sort=True):
                rho = h["rho"].to_numpy(float)
                rows.append({"controller": ctrl, "axis": axis, "value": float(value),
                             "n": len(h), "rho_min": float(np.nanmin(rho)),
                             "rho_max": float(np.nanmax(rho)),
                             f"frac_le_{STABLE_MARGIN}": float(np.mean(rho <= STABLE_MARGIN)),
                             "frac_lt_1": float(np.mean(rho < 1.0))})
    return pd.DataFrame(rows)


def add_stability_arguments(parser):
    """Adds the `jaxmpc stability SPEC` options to an argparse parser."""
    parser.add_argument("spec", help="sweep spec (TOML), e.g. sweeps/stability_robot.toml; an "
                                     "optional [stability] table sets the defaults below")
    parser.add_argument("--out", default="results",
                        help="parent folder (default: results/); files go to OUT/<name>_stability")
    parser.add_argument("--fixed-point", choices=FIXED_POINTS, default=None,
                        help="linearise at the nominal point (default) or at the Newton "
                             "fixed point")
    parser.add_argument("--fast-compile", action="store_true", default=None,
                        help="compile with XLA's CPU optimisation off (StabilityConfig."
                             "fast_compile; needed for the robot MPC on jax 0.10.2)")
    parser.add_argument("--speed", type=float, default=None,
                        help="pendulum operating speed [rad/s] (default 4)")
    parser.add_argument("--validate", choices=("none",) + VALIDATION_MODES, default=None,
                        help="also run the nonlinear rollouts and report the agreement "
                             "(default: none)")
    parser.add_argument("--duration", type=float, default=None,
                        help="validation run length [s] (default: 2 s hold, spec's trajectory)")
    parser.add_argument("--noise", type=float, default=None,
                        help="validation sensor noise [rad] (default 1e-6)")
    parser.add_argument("--bound", type=float, default=None,
                        help="validation divergence bound (default: the spec's or LoopConfig's)")
    parser.add_argument("--kick", type=float, default=None,
                        help="validation: start the robot's hold this far off its pose [m] and "
                             "report the growth rate of the free response, exact encoders "
                             "only (use with --noise 0 and --x64, e.g. --kick 1e-8)")
    parser.add_argument("--chunk-size", type=int, default=None, help="variants per compiled call")
    parser.add_argument("--x64", action="store_true", help="run in float64")
    return parser


def _validation(spec, scfg, vcfg, df, out: Path, chunk_size) -> tuple:
    """Runs the check, writes its files; returns (observed table, summary fields)."""
    import pandas as pd

    observed, seconds = validate(spec, scfg, vcfg, chunk_size=chunk_size, progress=True)
    observed.to_parquet(out / "validation.parquet")
    key = ["variant", "controller"]
    merged = observed.merge(df[key + ["rho", "predicted_unstable"]], on=key)
    agree = pd.concat([agreement_table(merged, "unstable_observed"),
                       agreement_table(merged, "diverged")], ignore_index=True)
    agree.to_csv(out / "agreement.csv", index=False)
    text = markdown(agree)
    (out / "agreement.md").write_text(text + "\n")
    print(f"   validation ({vcfg.mode}, {seconds:.1f} s):")
    print(text)
    fields = dict(validation=dataclasses.asdict(vcfg), validation_seconds=seconds,
                  agreement=agree.to_dict(orient="records"))
    if vcfg.kick:
        merged = observed.merge(df[key + ["rho"]], on=key)
        growth = growth_table(merged)
        text = markdown(growth)
        (out / "growth.md").write_text(text + "\n")
        print("   growth rate of the kicked hold against rho:")
        print(text)
        fields["growth"] = growth.to_dict(orient="records")
    return observed, fields


def main_stability(args) -> int:
    """Entry point of `jaxmpc stability SPEC` (see the module docstring)."""
    from pandas.api.types import is_numeric_dtype

    from jaxmpc.plots.stability import plot_map

    if args.x64:
        jax.config.update("jax_enable_x64", True)
    t_start = time.perf_counter()
    spec, given = load_stability_spec(args.spec)
    scfg, mode, vkw = settings(given, speed=args.speed, fixed_point=args.fixed_point,
                               fast_compile=getattr(args, "fast_compile", None),
                               validate=args.validate, duration=args.duration,
                               noise_std=args.noise, error_bound=args.bound,
                               kick=getattr(args, "kick", None))
    vcfg = ValidationConfig(mode=mode, **vkw) if mode != "none" else None
    out = output_dir(args.out, f"{spec.name}_stability")
    out.mkdir(parents=True, exist_ok=True)
    print(f"== {args.spec}: {spec.n_variants} variants x {len(spec.controllers)} controllers "
          f"-> {out}")
    df, timing = stability_map(spec, scfg, chunk_size=args.chunk_size, progress=True)
    t_map = time.perf_counter() - t_start
    df.to_parquet(out / "stability.parquet")
    df.to_csv(out / "stability.csv", index=False)
    print(map_summary(df))
    axes = [a for a in list(spec.grid) + list(spec.random)
            if a in df.columns and df[a].nunique() > 1 and is_numeric_dtype(df[a])]
    table = axis_table(df, axes)
    table.to_csv(out / "axes.csv", index=False)
    (out / "axes.md").write_text(markdown(table, digits=4) + "\n")
    if 0 < len(table) <= 40:
        print(markdown(table, digits=4))
    print(f"   map: {t_map:.1f} s wall (compile {timing['compile_s']:.1f} s, run "
          f"{timing['run_s']:.1f} s, eigenvalues {timing['eig_s']:.2f} s)")
    summary = dict(spec=str(args.spec), n_variants=spec.n_variants,
                   controllers=list(spec.controllers), map_seconds=t_map, **timing,
                   x64=bool(jax.config.jax_enable_x64), stability=dataclasses.asdict(scfg))
    observed = None
    if vcfg is not None:
        observed, fields = _validation(spec, scfg, vcfg, df, out, args.chunk_size)
        summary.update(fields)
    for p in plot_map(df, out, observed):
        print(f"   wrote {p}")
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
    return 0


__all__ = ["NOT_FIXED", "STABLE_MARGIN", "add_stability_arguments", "axis_table",
           "main_stability", "map_summary", "markdown"]
