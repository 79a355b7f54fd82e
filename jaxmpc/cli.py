"""Command line: `jaxmpc sweep | report | replay | tune | stability | reproduce | compare |
export-mjcf`.

Every subcommand validates its inputs completely before anything compiles. Every
error reaches one handler (`main`): one line on stderr, "jaxmpc: error: ...", and
exit status 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time


def _sweep(args) -> int:
    from jaxmpc import report, sweep
    from jaxmpc.io.results import output_dir

    specs = [sweep.load_spec(s) for s in args.spec]  # validate all before running any
    if args.chunk_size is not None:
        if args.chunk_size < 1:
            raise ValueError(f"--chunk-size: got {args.chunk_size}; expected an integer >= 1")
        specs = [dataclasses.replace(s, chunk_size=args.chunk_size) for s in specs]
    if args.backend is not None:
        from jaxmpc.plants import registry

        for s in specs:
            try:
                registry.check_backend(s.plant, args.backend)
            except ValueError as e:
                raise ValueError(f"--backend: {e}") from None
        specs = [dataclasses.replace(s, backend=args.backend) for s in specs]
    outs = [output_dir(args.out, s.name) for s in specs]
    for spec in specs:
        sweep.check_size(spec)
    for spec, path, out in zip(specs, args.spec, outs):
        size = sweep.projected_size(spec)
        print(f"== {path}: {spec.n_variants:,} variants x {len(spec.controllers)} controllers = "
              f"{size['rows']:,} rows (~{size['bytes'] / 2**20:.3g} MiB of results) -> {out}")
        print(f"   gains: {sweep.describe_gains(spec)}")
        result = sweep.run_sweep(spec, out, resume=args.resume, force=args.force,
                                 progress=not args.quiet,
                                 replay_programs=not (spec.stream or args.no_replays))
        print(f"   {result.rows} rows in {result.seconds:.1f} s: {result.compile_s:.1f} s "
              f"compiling, then {result.variant_steps_per_s:.3g} variant-steps/s")
        if spec.stream:
            print("   [sweep] stream = true: no in-memory report; read results.parquet by "
                  "row groups")
            continue
        t0 = time.perf_counter()
        text, pngs = report.report(out, replays=not args.no_replays,
                                   programs=result.replay_programs)
        print(text)
        for p in pngs:
            print(f"   wrote {p}")
        print(f"   report in {time.perf_counter() - t0:.1f} s")
    return 0


def _report(args) -> int:
    from jaxmpc import report

    if args.k < 1:
        raise ValueError(f"--k: got {args.k}; expected an integer >= 1")
    text, pngs = report.report(args.results, args.out, k=args.k, replays=not args.no_replays)
    print(text)
    for p in pngs:
        print(f"wrote {p}")
    return 0


def _replay(args) -> int:
    from pathlib import Path

    from jaxmpc.plots.replay import replay_figure
    from jaxmpc.sweep.replay import Replayer, ReplayMismatch, select_rows

    replayer = Replayer(args.results,
                        say=lambda m: print(f"jaxmpc: warning: {m}", file=sys.stderr))
    rows = select_rows(replayer.table, args.row, args.worst, args.k, args.where)
    out = Path(args.out) if args.out else Path(args.results) / "replays"
    differs = []
    for row in rows:
        r = replayer.replay(row, overlay=args.overlay)
        fig = replay_figure(r, out / f"row_{row}{'_overlay' if args.overlay else ''}.png")
        print(f"row {row} ({r.variant['controller']}, variant {r.variant['variant']}, "
              f"status {r.replayed['status']}): {r.verdict()}")
        print(f"   wrote {fig}")
        if r.mismatches:
            differs.append(row)
    if differs and replayer.same_machine:
        raise ReplayMismatch(f"{args.results}: rows {differs} replayed differently from the "
                             "stored metrics on the sweep's own devices and versions")
    return 0


def _export(args) -> int:
    from jaxmpc.plants import mjx

    for p in mjx.export_mjcf(args.out):
        print(f"wrote {p}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from jaxmpc import reproduce, stability, tuning

    parser = argparse.ArgumentParser(
        prog="jaxmpc", description=__doc__.splitlines()[0],
        epilog="Environment: JAXMPC_CACHE_DIR (compile cache folder, 'off' disables it); "
               "JAXMPC_CPU_DEVICES (XLA CPU devices that sweep, report and replay shard their "
               "chunks over; default 2 per core, 'off' = 1); JAXMPC_VMAP_WIDTH (variants a "
               "device runs at once, in sequential slices; default 256 on a CPU, 'off' = "
               "all of its chunk).")
    parser.add_argument("--no-cache", action="store_true",
                        help="no persistent compilation cache (default: $JAXMPC_CACHE_DIR, "
                             "else ~/.cache/jaxmpc; JAXMPC_CACHE_DIR=off also disables it)")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("sweep", help="run vmapped sweeps from TOML specs, then report")
    p.add_argument("spec", nargs="+", help="sweep spec(s), e.g. sweeps/demo_pendulum.toml")
    p.add_argument("--out", default="results",
                   help="parent folder of the results; each spec writes OUT/<its name>")
    p.add_argument("--resume", action="store_true",
                   help="continue an interrupted sweep (verifies and recomputes chunks)")
    p.add_argument("--force", action="store_true",
                   help="replace an existing results folder (only one jaxmpc wrote)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--chunk-size", type=int, help="variants per compiled call (overrides the spec)")
    p.add_argument("--backend", help="plant backend: jax, mjx, pallas (the robot's plant step "
                                     "as one fused GPU kernel) or cpu_kernel (the same as one "
                                     "C++ kernel on the CPU); overrides the spec")
    p.add_argument("--no-replays", action="store_true",
                   help="leave the replays of the worst flagged rows out of report.html")
    p.set_defaults(func=_sweep, sharded=True)

    p = sub.add_parser("report", help="summary table, plots and report.html of a results folder")
    p.add_argument("results")
    p.add_argument("--out", help="plot folder (default: RESULTS/plots)")
    p.add_argument("--k", type=int, default=3,
                   help="worst rows of each flag replayed into report.html (default 3)")
    p.add_argument("--no-replays", action="store_true", help="no replays in report.html")
    p.set_defaults(func=_report, sharded=True)

    p = sub.add_parser("replay", help="re-run rows of a results folder with traces, check "
                                      "them against the stored metrics and plot them")
    p.add_argument("results", help="a results folder (holding meta.json and results.parquet)")
    p.add_argument("--row", type=int, action="append",
                   help="row number of results.parquet (repeatable)")
    p.add_argument("--worst", metavar="METRIC",
                   help="the worst rows by METRIC (largest; smallest for min_tension)")
    p.add_argument("--where", metavar="EXPR",
                   help="a pandas query on the results table, e.g. \"status == 'slack_cable'\" "
                        "(dotted names in backticks: `payload.mass` > 0.2)")
    p.add_argument("--k", type=int, default=1, help="how many rows --worst/--where replay")
    p.add_argument("--overlay", action="store_true",
                   help="overlay the other controller on the same variant")
    p.add_argument("--out", help="figure folder (default: RESULTS/replays)")
    p.set_defaults(func=_replay, sharded=True)

    from jaxmpc import compare

    # Commands whose arguments and runner live in their own room.
    for name, help_, add_arguments, run in (
            ("tune", "autotuning from a TOML spec", tuning.add_tune_arguments,
             tuning.main_tune),
            ("stability", "spectral-radius map of the linearised closed loop",
             stability.add_stability_arguments, stability.main_stability),
            ("reproduce", "the paper's experiments: figures and table",
             reproduce.add_reproduce_arguments, reproduce.main_reproduce),
            ("compare", "Pareto fronts (tracking error vs RMS du), PID vs MPC",
             compare.add_compare_arguments, compare.main_compare)):
        p = sub.add_parser(name, help=help_)
        add_arguments(p)
        p.set_defaults(func=run)

    p = sub.add_parser("export-mjcf", help="write the MuJoCo models of both plants")
    p.add_argument("--out", default="mjcf")
    p.set_defaults(func=_export)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Runs one subcommand; returns the exit status (2 for any input or output error)."""
    args = build_parser().parse_args(argv)
    from jaxmpc.core.batching import environment_width
    from jaxmpc.core.cache import enable_compile_cache
    from jaxmpc.core.devices import split_cpu

    enable_compile_cache(enabled=not args.no_cache)
    try:
        if getattr(args, "sharded", False):  # sweeps and their replays shard their chunks
            split_cpu()  # before any JAX operation; $JAXMPC_CPU_DEVICES overrides
            environment_width()  # $JAXMPC_VMAP_WIDTH checked before any work
        return int(args.func(args) or 0)
    except (ValueError, OSError) as e:  # SpecError and OutputError are ValueErrors
        print(f"jaxmpc: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())


__all__ = ["build_parser", "main"]
