"""Where a sweep's cold start goes: trace, lower, compile and one chunk's run, per program.

    python benchmarks/compile_breakdown.py [--spec sweeps/hp_mismatch_payload.toml]
        [--backend pallas] [--traces] [--chunk N]

For each compiled program of the spec (one per controller and static group), timed
one after the other with the persistent compile cache off (so every compile is
paid): `jit(...).trace` (Python: the GIL serialises it across threads), `.lower`
(StableHLO), `.compile` (XLA, and Triton for a Pallas kernel) and the median of 3
runs of one chunk. `--traces` builds the traced program a GPU sweep runs
(`sweep.runs_traced`). XLA_FLAGS from the environment apply, so two runs of this
script compare compiler options (for example `--xla_gpu_autotune_level=0`); the
table's last column lets a faster compile be checked against a slower run.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _bench import SMOKE, device_line  # noqa: E402

from jaxmpc import sweep  # noqa: E402
from jaxmpc.sweep import run as sweep_run  # noqa: E402

ROOT = Path(__file__).parents[1]


def timed(f, *args):
    """(f(*args), seconds)."""
    t = time.perf_counter()
    out = f(*args)
    return out, time.perf_counter() - t


def breakdown(spec, chunk: int, traces: bool, only: str | None = None) -> list[dict]:
    jobs = [j for j in sweep_run.plan(spec, chunk) if only is None or j.controller == only]
    rows = []
    for job in sweep_run.first_jobs(jobs).values():
        runner, values, cfg, _ = sweep_run.job_program(spec, job, chunk, traces=traces)
        traced, t_trace = timed(runner.trace, values)
        lowered, t_lower = timed(traced.lower)
        compiled, t_compile = timed(lowered.compile)
        run = lambda v, f=compiled: jax.block_until_ready(f(v))  # noqa: E731
        run(values)
        runs = [timed(run, values)[1] for _ in range(3)]
        rows.append(dict(program=f"{job.controller} {dict(job.static) or ''}".strip(),
                         trace=t_trace, lower=t_lower, compile=t_compile,
                         run=float(np.median(runs)), steps=chunk * cfg.n_steps))
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--spec", default=str(ROOT / "sweeps" / "hp_mismatch_payload.toml"))
    p.add_argument("--backend", default=None, help="override the spec's plant backend")
    p.add_argument("--traces", action="store_true", help="the traced programs (GPU sweep)")
    p.add_argument("--chunk", type=int, default=None, help="default: the sweep's own")
    p.add_argument("--only", choices=["mpc", "pid"], help="one controller's programs")
    p.add_argument("--effort", type=float, default=None,
                   help="jax_exec_time_optimization_effort in [-1, 1] (less compiler work)")
    a = p.parse_args()
    jax.config.update("jax_enable_compilation_cache", False)
    if a.effort is not None:
        jax.config.update("jax_exec_time_optimization_effort", a.effort)
    spec = sweep.load_spec(ROOT / "sweeps" / "demo_robot.toml" if SMOKE else a.spec)
    if a.backend:
        spec = dataclasses.replace(spec, backend=a.backend)
    chunk = a.chunk or (64 if SMOKE else sweep_run.chunk_size(spec))
    print(device_line())
    print(f"spec {spec.name}, effort {a.effort}, backend {spec.backend}, chunk {chunk}, traces {a.traces}")
    rows = breakdown(spec, chunk, a.traces, a.only)
    print("\n| program | trace [s] | lower [s] | compile [s] | one chunk [s] | variant-steps/s |")
    print("|---|---:|---:|---:|---:|---:|")
    for r in rows:
        print(f"| {r['program']} | {r['trace']:.2f} | {r['lower']:.2f} | {r['compile']:.2f} "
              f"| {r['run']:.3f} | {r['steps'] / r['run']:.3g} |")
    tot = {k: sum(r[k] for r in rows) for k in ("trace", "lower", "compile")}
    print(f"| sum | {tot['trace']:.2f} | {tot['lower']:.2f} | {tot['compile']:.2f} | | |")


if __name__ == "__main__":
    main()
