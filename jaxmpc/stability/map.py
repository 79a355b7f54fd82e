"""The stability map: `linearise` over every (variant, controller) of a sweep spec.

The variants, their chunks and their loops come from `jaxmpc.sweep` (`plan`,
`chunk_values`, `loop_config`, `base_scenario`, `build_scenario`), so a map row
and a sweep row of the same spec are the same plant.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor

import jax
import numpy as np

from jaxmpc import sweep
from jaxmpc.core.cache import exported
from jaxmpc.core.compile import compile_lowered
from jaxmpc.stability.linear import linearise, spectral_radius
from jaxmpc.stability.spec import StabilityConfig


def jobs(spec: sweep.SweepSpec, chunk_size: int | None = None) -> tuple[int, Iterator[sweep.Job]]:
    """(chunk, the jobs of `spec`): contiguous row ranges of one static group
    under one controller, `chunk` rows each (the last of a group padded;
    default: the spec's chunk size, at most a group's rows)."""
    group = max(len(rows) for _, rows in spec.variants.groups())
    chunk = min(chunk_size or spec.chunk_size, group)
    return chunk, sweep.plan(spec, chunk)


def row_columns(spec: sweep.SweepSpec, job: sweep.Job) -> dict[str, np.ndarray]:
    """The variant index, axis values and controller of a job's rows."""
    rows = np.arange(job.rows.start, job.rows.stop)
    table = spec.variants.rows(rows)
    cols = {"variant": rows}
    cols.update({a: table[a] for a in list(spec.grid) + list(spec.random)})
    cols["controller"] = np.full(len(rows), job.controller, dtype=object)
    return cols


def group_key(job: sweep.Job, *extra) -> tuple:
    """The compiled function a job runs on: one per controller and static group."""
    return (*extra, job.controller, tuple(job.static.items()))


def stability_map(spec: sweep.SweepSpec, scfg: StabilityConfig = StabilityConfig(), *,
                  chunk_size: int | None = None, progress: bool = False,
                  compile_workers: int | None = None):
    """Linearises every (variant, controller) of `spec` and returns a pandas
    DataFrame, one row each, and the timings.

    Columns: the variant's axis values, controller, rho (spectral radius after
    dropping `scfg.drop_for` eigenvalues nearest 1), rho_all (no drop),
    lam_re, lam_im (the dominant eigenvalue), f_osc [Hz] (its frequency,
    |arg lam| / (2 pi Ts)), residual, residual0, offset [rad], u_margin [A],
    predicted_unstable (rho > 1), fixed_point (the method used), n_states.

    Args:
      chunk_size: variants per compiled call (default: the spec's).
      compile_workers: threads compiling the (controller, group) functions
        (default: the CPU count).
    Returns:
      (DataFrame, {"compile_s": ... (tracing included), "run_s": ..., "eig_s": ...}).
    """
    import pandas as pd

    chunk, planned = jobs(spec, chunk_size)
    planned = list(planned)
    timing = {"compile_s": 0.0, "run_s": 0.0, "eig_s": 0.0}
    # One compiled function per (controller, static group). They are traced
    # here and compiled concurrently: XLA compiles off the GIL, and the robot's
    # compile (about 60 s for MPC + PID on an idle 2-core CPU) is the bulk of
    # the map's time.
    t = time.perf_counter()
    lowered, cfgs = {}, {}
    for job in planned:
        key = group_key(job)
        if key not in lowered:
            cfg = cfgs[key] = sweep.loop_config(spec, job.controller, job.static, quantize=False)
            base = sweep.base_scenario(spec, cfg)
            fn = jax.jit(jax.vmap(lambda v, cfg=cfg, base=base: linearise(
                cfg, sweep.build_scenario(spec, cfg, base, v), scfg)))
            values = sweep.chunk_values(spec, job.padded(chunk))
            # Traced once over runs (the compile cache keeps the executable, this the trace).
            program = exported(fn, (values,), repr(("linearise", repr(scfg),
                                                     sweep.program_key(spec, cfg, base))))
            lowered[key] = program.lower(values)
    workers = max(1, min(len(lowered), compile_workers or os.cpu_count() or 1))
    with ThreadPoolExecutor(workers) as pool:
        fns = dict(zip(lowered, pool.map(lambda low: compile_lowered(low, scfg.fast_compile),
                                         lowered.values())))
    timing["compile_s"] = time.perf_counter() - t
    frames = []
    for job in planned:
        key = group_key(job)
        cfg, n = cfgs[key], len(job.rows)
        t = time.perf_counter()
        lin = jax.tree_util.tree_map(lambda x: np.asarray(x)[:n], jax.block_until_ready(
            fns[key](sweep.chunk_values(spec, job.padded(chunk)))))
        timing["run_s"] += time.perf_counter() - t
        t = time.perf_counter()
        rho, dom = spectral_radius(lin.J, scfg.drop_for(cfg))
        rho_all, _ = spectral_radius(lin.J)
        timing["eig_s"] += time.perf_counter() - t
        cols = row_columns(spec, job)
        cols.update(
            rho=rho, rho_all=rho_all, lam_re=dom.real, lam_im=dom.imag,
            f_osc=np.abs(np.angle(dom)) / (2 * np.pi * cfg.Ts),
            **{k: getattr(lin, k).astype(np.float64)
               for k in ("residual", "residual0", "offset", "u_margin")},
            predicted_unstable=rho > 1.0,
            fixed_point=np.full(n, scfg.method_for(cfg), dtype=object),
            n_states=np.full(n, lin.J.shape[-1]))
        frames.append(pd.DataFrame(cols))
        if progress:
            print(f"   {job.controller} {job.static or ''}: {n} variants linearised", flush=True)
    return pd.concat(frames, ignore_index=True), timing


__all__ = ["group_key", "jobs", "row_columns", "stability_map"]
