"""Command line: `jaxmpc sweep | report | reproduce | tune | stability | compare | export-mjcf`."""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path


def _sweep(args) -> int:
    from jaxmpc import report, sweep

    specs = [sweep.load_spec(s) for s in args.spec]  # validate all before running any
    if args.chunk_size is not None:
        if args.chunk_size < 1:
            raise ValueError(f"--chunk-size: got {args.chunk_size}; expected an integer >= 1")
        specs = [dataclasses.replace(s, chunk_size=args.chunk_size) for s in specs]
    for spec, path in zip(specs, args.spec):
        out = Path(args.out) / spec.name if args.out else Path("results") / spec.name
        print(f"== {path}: {spec.n_variants} variants x {len(spec.controllers)} controllers -> {out}")
        result = sweep.run_sweep(spec, out, resume=args.resume, force=args.force,
                                 progress=not args.quiet)
        print(f"   {result.rows} rows in {result.seconds:.1f} s "
              f"({result.variant_steps_per_s:.3g} variant-steps/s, compile included)")
        text, pngs = report.report(out)
        print(text)
        for p in pngs:
            print(f"   wrote {p}")
    return 0


def _report(args) -> int:
    from jaxmpc import report

    text, pngs = report.report(args.results, args.out)
    print(text)
    for p in pngs:
        print(f"wrote {p}")
    return 0


def _export(args) -> int:
    from jaxmpc.plants import mjx

    for p in mjx.export_mjcf(args.out):
        print(f"wrote {p}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="jaxmpc", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("sweep", help="run vmapped sweeps from TOML specs, then report")
    p.add_argument("spec", nargs="+", help="sweep spec(s), e.g. sweeps/demo_pendulum.toml")
    p.add_argument("--out", help="parent folder of the results (default: results/)")
    p.add_argument("--resume", action="store_true", help="continue an interrupted sweep")
    p.add_argument("--force", action="store_true", help="overwrite an existing output")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--chunk-size", type=int, help="variants per compiled call (overrides the spec)")
    p.set_defaults(func=_sweep)

    p = sub.add_parser("report", help="summary table and plots of a results folder")
    p.add_argument("results")
    p.add_argument("--out", help="plot folder (default: RESULTS/plots)")
    p.set_defaults(func=_report)

    p = sub.add_parser("export-mjcf", help="write the MuJoCo models of both plants")
    p.add_argument("--out", default="mjcf")
    p.set_defaults(func=_export)

    from jaxmpc import reproduce, stability, tuning

    p = sub.add_parser("reproduce", help="the paper's experiments: figures and table")
    reproduce.add_reproduce_arguments(p)
    p.set_defaults(func=reproduce.main_reproduce)
    p = sub.add_parser("tune", help="gradient autotuning from a TOML spec")
    tuning.add_tune_arguments(p)
    p.set_defaults(func=tuning.main_tune)
    p = sub.add_parser("stability", help="spectral-radius map of the linearised closed loop")
    stability.add_stability_arguments(p)
    p.set_defaults(func=stability.main_stability)
    from jaxmpc import compare

    p = sub.add_parser("compare", help="Pareto fronts (tracking error vs RMS du), PID vs MPC")
    compare.add_compare_arguments(p)
    p.set_defaults(func=compare.main_compare)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileExistsError, FileNotFoundError) as e:
        print(f"jaxmpc: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
