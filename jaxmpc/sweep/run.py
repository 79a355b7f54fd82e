"""Running a sweep: plan the chunks, check the size, run them, store them safely.

Execution: variants run in fixed-size chunks through one jitted `vmap(rollout)` per
(controller, static group), compiled once per spec and group, not per chunk (the
last chunk of a group is padded). All of a sweep's programs are compiled before
the first chunk runs, side by side in threads (XLA compiles without the GIL), so
a sweep of several controllers or groups waits for its slowest compile, not for
their sum; with the compile cache on, each program is traced once over all runs
(`jaxmpc.core.cache.exported`). On an accelerator a sweep followed by a report runs
the replays' traced programs, so the report compiles nothing more (`runs_traced`);
chunk k+1 is dispatched before chunk k is written. Chunks are sharded over all local
devices along the variant axis (on a CPU, `jaxmpc.core.devices` splits the cores into several
devices). Each chunk is written atomically as its own Parquet file with a
checksum (`jaxmpc.io.results`); `resume` verifies every finished chunk and
recomputes a missing or corrupt one, so an interrupted sweep (Ctrl-C, SIGKILL, a
truncated file) ends bit-identical to an uninterrupted one. The final table,
`results.parquet`, has one row per (variant, controller); it is assembled chunk by
chunk, never whole in memory.
"""

from __future__ import annotations

import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator

import jax
import jax.numpy as jnp
import numpy as np

from jaxmpc import rollout as ro
from jaxmpc.core.batching import batched_program, default_width
from jaxmpc.core.cache import exported
from jaxmpc.core.devices import usable_cores
from jaxmpc.io import results as store
from jaxmpc.sweep.spec import (SweepSpec, base_scenario, build_scenario, describe_gains,
                               loop_config)

STATUSES = ("ok", "diverged", "slack_cable", "fk_not_converged")
METRIC_COLUMNS = ("rms_error", "rms_error_worst", "max_error", "sse", "overshoot",
                  "settling_time", "rms_current", "rms_du", "min_tension", "max_fk_residual",
                  "diverged", "status")
MEMORY_FRACTION = 0.5
"""A results table larger than this fraction of the machine's memory must stream."""


def metric_columns(m: ro.Metrics, cfg: ro.LoopConfig) -> dict[str, np.ndarray]:
    """Flattens batched Metrics (V, ...) into table columns, with the status.

    The status is the worst flag: diverged, then fk_not_converged (FK residual above
    cfg.fk_tolerance), then slack_cable (a cable pushed: min tension < 0), else ok.
    """
    cols = {
        "rms_error": np.mean(m.rms_error, axis=-1),
        "rms_error_worst": np.max(m.rms_error, axis=-1),
        "max_error": np.max(m.max_error, axis=-1),
        "sse": np.asarray(m.sse),
        "overshoot": np.max(m.overshoot, axis=-1),
        "settling_time": np.asarray(m.settling_time),
        "rms_current": np.mean(m.rms_current, axis=-1),
        "rms_du": np.mean(m.rms_du, axis=-1),
        "min_tension": np.asarray(m.min_tension),
        "max_fk_residual": np.asarray(m.max_fk_residual),
    }
    cols = {k: np.asarray(v, np.float64) for k, v in cols.items()}
    cols["diverged"] = np.asarray(m.diverged)
    status = np.full(cols["sse"].shape, "ok", dtype=object)
    status[cols["min_tension"] < 0] = "slack_cable"
    status[cols["max_fk_residual"] > cfg.fk_tolerance] = "fk_not_converged"
    status[cols["diverged"]] = "diverged"
    cols["status"] = status
    return cols


# ------------------------------------------------------------------ the plan


@dataclass(frozen=True)
class Job:
    """One compiled call: `rows` (a contiguous range) of one static group under one
    controller, written as chunks/<file>."""

    index: int
    controller: str
    static: dict
    rows: range
    file: str

    def padded(self, chunk: int) -> np.ndarray:
        """The row indices, padded to `chunk` with the last row."""
        rows = np.arange(self.rows.start, self.rows.stop)
        return np.concatenate([rows, np.full(chunk - len(rows), rows[-1])])


def chunk_size(spec: SweepSpec) -> int:
    """The spec's chunk size, rounded to a multiple of the local device count."""
    n_dev = len(jax.local_devices())
    return max(n_dev, (spec.chunk_size // n_dev) * n_dev)


def plan(spec: SweepSpec, chunk: int) -> Iterator[Job]:
    """Every job of `spec` in a fixed order (controllers, static groups, chunks)."""
    index = 0
    for controller in spec.controllers:
        for static, rows in spec.variants.groups():
            tag = "_".join([controller] + [f"{k}-{v}" for k, v in static.items()])
            for n, start in enumerate(range(rows.start, rows.stop, chunk)):
                yield Job(index, controller, static, range(start, min(start + chunk, rows.stop)),
                          f"{tag}_{n:06d}.parquet")
                index += 1


def projected_size(spec: SweepSpec) -> dict:
    """Rows and bytes of the final table, before any work."""
    rows = spec.n_variants * len(spec.controllers)
    columns = len(spec.grid) + len(spec.random) + len(METRIC_COLUMNS) + 2
    return {"variants": spec.n_variants, "rows": rows, "columns": columns,
            "bytes": rows * columns * 8}


def _memory_bytes() -> int:
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return 8 << 30


def check_size(spec: SweepSpec) -> dict:
    """The projected size; refuses a table that would not fit in memory unless the
    spec streams it (`[sweep] stream = true`).

    Raises:
      ValueError: naming the projected rows and memory against the machine's.
    """
    size = projected_size(spec)
    limit = MEMORY_FRACTION * _memory_bytes()
    if size["bytes"] > limit and not spec.stream:
        raise ValueError(
            f"sweep: {size['variants']:,} variants x {len(spec.controllers)} controllers = "
            f"{size['rows']:,} rows, a results table of about {size['bytes'] / 2**30:.3g} GiB; "
            f"expected at most {limit / 2**30:.3g} GiB ({MEMORY_FRACTION:.0%} of this machine's "
            "memory), or set [sweep] stream = true to write it without loading it")
    return size


# ------------------------------------------------------------------ running


def variant_sharding() -> jax.sharding.NamedSharding:
    """The variant axis split over a 1-D mesh of all local devices."""
    devices = jax.local_devices()
    mesh = jax.sharding.Mesh(np.asarray(devices), ("variants",))
    return jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("variants"))


def make_chunk_runner(spec: SweepSpec, cfg: ro.LoopConfig, base: ro.Scenario | None = None,
                      sharding=None):
    """One jitted, batched function {axis: (C,)} -> Metrics (C, ...), compiled once: split
    over `sharding`'s devices and, on a CPU, run in slices (`jaxmpc.core.batching`);
    `base`: the spec's `base_scenario` (computed when None)."""
    base = base_scenario(spec, cfg) if base is None else base
    return batched_program(lambda values: ro.rollout(cfg, build_scenario(spec, cfg, base, values)),
                           sharding)


def program_key(spec: SweepSpec, cfg: ro.LoopConfig, base: ro.Scenario | None = None) -> str:
    """Everything `make_chunk_runner`'s program depends on besides its arguments and
    the code: the LoopConfig, the plant, the seed and the closed-over base scenario
    (`base`, computed when None)."""
    import hashlib

    base = base_scenario(spec, cfg) if base is None else base
    leaves, tree = jax.tree_util.tree_flatten(base)
    digest = hashlib.sha256(str(tree).encode())
    for x in leaves:
        x = np.asarray(x)
        digest.update(f"{x.dtype}{x.shape}".encode())
        digest.update(x.tobytes())
    return repr((repr(cfg), spec.plant, spec.seed, digest.hexdigest(), default_width()))


def program_of(job: Job) -> tuple:
    """The compiled program a job runs: (controller, static items)."""
    return (job.controller, tuple(job.static.items()))


def first_jobs(jobs) -> dict:
    """{program_of(job): the first job of `jobs` that runs it}, in the jobs' order."""
    first: dict = {}
    for job in jobs:
        first.setdefault(program_of(job), job)
    return first


def job_program(spec: SweepSpec, job: Job, chunk: int, sharding=None, **changes) -> tuple:
    """(jitted chunk runner, example chunk values, LoopConfig, program_key) of the program
    `job` runs, its chunk padded to `chunk`; `changes` go to the LoopConfig."""
    cfg = loop_config(spec, job.controller, job.static, **changes)
    values = chunk_values(spec, job.padded(chunk), sharding)
    base = base_scenario(spec, cfg)
    return (make_chunk_runner(spec, cfg, base, sharding), values, cfg,
            program_key(spec, cfg, base))


def compile_runners(spec: SweepSpec, jobs: list[Job], chunk: int, sharding=None,
                    workers: int | None = None, **changes) -> dict:
    """{program_of(job): (compiled runner, LoopConfig)} for every program `jobs` need,
    each lowered on its first job's chunk and compiled ahead of time. Tracing holds
    the GIL, so the programs are traced one after the other in the calling thread,
    the MPC's first (the longest compile); each is compiled in a pool thread
    (`workers` at once, default one per program, at most the usable cores) as soon as
    it is traced, while the next is traced (XLA compiles without the GIL). `changes`
    go to every LoopConfig (`traces=True`)."""
    first = first_jobs(jobs)

    def lowered(job: Job):
        fn, values, cfg, key = job_program(spec, job, chunk, sharding, **changes)
        return exported(fn, (values,), key).lower(values), cfg

    if not first:
        return {}
    workers = workers or max(1, min(len(first), usable_cores()))
    with ThreadPoolExecutor(workers) as pool:
        pending = {}
        for program, job in sorted(first.items(), key=lambda kv: kv[1].controller != "mpc"):
            low, cfg = lowered(job)
            pending[program] = (pool.submit(low.compile), cfg)
        return {program: (pending[program][0].result(), pending[program][1])
                for program in first}


MAX_TRACE_BYTES = 4 << 30
"""The largest traces of one chunk that a replay (or a traced sweep) will hold."""


def trace_bytes(chunk: int, cfg: ro.LoopConfig) -> int:
    """The memory of one chunk's traces (t, y, ref, q_meas, u, 6 tensions)."""
    itemsize = np.dtype(jnp.result_type(float)).itemsize
    return chunk * cfg.n_steps * (1 + 4 * cfg.n_joints + 6) * itemsize


def runs_traced(spec: SweepSpec, chunk: int) -> bool:
    """Whether a sweep followed by a report's replays runs its traced programs (the
    replay's, `traces=True`) for the chunks, dropping the traces on the device: on an
    accelerator, where a chunk's traces fit in MAX_TRACE_BYTES. The replays then reuse
    the sweep's compiled programs (half the compiles; on a GPU, compiling dominates a
    sweep) and are exact by construction. On a CPU the chunks run untraced."""
    return jax.default_backend() != "cpu" and all(
        trace_bytes(chunk, loop_config(spec, c, traces=True)) <= MAX_TRACE_BYTES
        for c in spec.controllers)


def dispatch_job(runner, spec: SweepSpec, job: Job, chunk: int, sharding=None) -> ro.Metrics:
    """Starts `job` (padded to `chunk`) through `runner` (`make_chunk_runner`) and returns
    its device arrays at once (JAX dispatches asynchronously)."""
    return runner(chunk_values(spec, job.padded(chunk), sharding))


def collect_job(metrics: ro.Metrics, job: Job) -> ro.Metrics:
    """The dispatched `metrics` of `job` as numpy (waits for them), the padding dropped."""
    return jax.tree_util.tree_map(lambda x: np.asarray(x)[:len(job.rows)], metrics)


def run_job(runner, spec: SweepSpec, job: Job, chunk: int, sharding=None) -> ro.Metrics:
    """The Metrics of `job`'s rows (numpy, traces included when the runner has them):
    `dispatch_job`, then `collect_job`. The sweep and its replay both go through
    `dispatch_job`, so a replayed row runs the same compiled shape as the sweep did."""
    return collect_job(dispatch_job(runner, spec, job, chunk, sharding), job)


def chunk_values(spec: SweepSpec, rows: np.ndarray, sharding=None) -> dict:
    """The dynamic axis values of `rows` as device arrays, plus "variant"."""
    table = spec.variants.rows(rows)
    dtype = jnp.result_type(float)
    values = {a: jnp.asarray(table[a], dtype) for a in spec.variants.dynamic_axes}
    values["variant"] = jnp.asarray(rows, jnp.int32)
    if sharding is not None:
        values = jax.device_put(values, sharding)
    return values


@dataclass
class SweepResult:
    out_dir: Path
    table_path: Path | None
    rows: int
    seconds: float
    """Wall time of the compiles and the chunks [s]."""
    variant_steps_per_s: float
    """Simulated variant-steps per second of the chunks, compiles excluded."""
    recomputed: list
    compile_s: float = 0.0
    """Wall time of compiling every program (side by side) [s]."""
    replay_programs: dict = field(default_factory=dict)
    """{program: (traced runner, LoopConfig)}: the sweep's own programs when it ran them
    traced (`runs_traced`); pass it to `Replayer(programs=...)`."""


def _metadata(spec: SweepSpec, chunk: int) -> dict:
    """meta.json: the machine, the spec's text and folder, and a copy of every gains
    file it read (so `jaxmpc replay` runs the gains the sweep ran, even if the file
    changed or moved since)."""
    gains_files = {}
    for table, gains in (("pid", spec.pid), ("mpc", spec.mpc)):
        file = gains.metadata.get("gains_file") if gains is not None else None
        if file:
            gains_files[table] = {"path": str(Path(file).resolve()), "text": Path(file).read_text()}
    spec_dir = str(Path(spec.base_dir).resolve()) if spec.base_dir is not None else None
    return {**store.machine_metadata(), "spec": spec.source, "spec_dir": spec_dir,
            "gains_files": gains_files, "name": spec.name, "gains": describe_gains(spec),
            "seed": spec.seed, "n_variants": spec.n_variants,
            "controllers": list(spec.controllers), "chunk_size": chunk,
            "backend": spec.backend, "vmap_width": default_width()}


def _prepare(out: Path, spec: SweepSpec, chunk: int, resume: bool, force: bool,
             say: Callable[[str], None]) -> None:
    """Refuses, clears or checks an existing output folder (before any work)."""
    if not out.exists():
        return
    if resume and store.is_ours(out):
        import json

        old = json.loads((out / "meta.json").read_text())
        if (old.get("spec") != spec.source or old.get("chunk_size") != chunk
                or old.get("backend", spec.backend) != spec.backend):
            raise ValueError(f"{out}: was written by a different spec, chunk size or "
                             "backend; use --force to start over")
        return
    if force:
        if not (out.is_dir() and not any(out.iterdir())):  # an empty folder holds nothing
            store.clear(out, say)
        return
    raise FileExistsError(f"{out} exists; pass --resume to continue it or --force to overwrite")


def run_sweep(spec: SweepSpec, out_dir: str | Path, *, resume: bool = False, force: bool = False,
              progress: bool = True, chunk_filter: Callable[[int], bool] | None = None,
              say: Callable[[str], None] = print,
              replay_programs: bool = False) -> SweepResult:
    """Runs (or resumes) a sweep and writes `out_dir/results.parquet`.

    Args:
      spec: a validated SweepSpec.
      out_dir: results folder; refused if it exists unless `resume` (then every
        finished chunk is verified, and a missing or corrupt one recomputed) or
        `force` (only a folder jaxmpc wrote is removed).
      chunk_filter: run only the chunks whose index it accepts (the share of one
        process when several hosts split a sweep; see the README). Sharing
        processes lock the folder together, against any exclusive writer.
      replay_programs: a report's replays follow: where `runs_traced`, the chunks run
        the replays' traced programs, and SweepResult.replay_programs holds them.
    Raises:
      ValueError (too large, other spec), FileExistsError, OutputError (a folder
      that is not jaxmpc's, or one in use by another process).
    """
    from tqdm import tqdm

    start = time.perf_counter()
    out = Path(out_dir)
    chunk = chunk_size(spec)
    check_size(spec)
    _prepare(out, spec, chunk, resume, force, say)
    chunks_dir = out / "chunks"
    with store.FolderLock(out, share=chunk_filter is not None):
        chunks_dir.mkdir(parents=True, exist_ok=True)
        meta = _metadata(spec, chunk)
        store.write_json(out / "meta.json", meta)
        todo, recomputed = [], []
        for job in plan(spec, chunk):
            if chunk_filter is not None and not chunk_filter(job.index):
                continue
            valid, why = store.chunk_is_valid(chunks_dir / job.file)
            if valid:
                continue
            if why != "missing":
                say(f"   recomputing {job.file}: {why}")
                recomputed.append(job.file)
            todo.append(job)
        sharding = variant_sharding()
        t0 = time.perf_counter()
        traced = replay_programs and runs_traced(spec, chunk)
        runners = compile_runners(spec, todo, chunk, sharding, traces=traced)
        compile_s = time.perf_counter() - t0
        done_steps = 0
        bar = tqdm(total=sum(len(j.rows) for j in todo), unit="variant", disable=not progress,
                   desc=spec.name)

        def write(job: Job, dispatched: ro.Metrics) -> int:
            """Fetches and writes one chunk; returns its variant-steps."""
            cfg = runners[program_of(job)][1]
            metrics = collect_job(dispatched, job)
            store.write_chunk(chunks_dir / job.file,
                              lambda p: _write_rows(p, spec, job, metrics, cfg))
            bar.update(len(job.rows))
            return len(job.rows) * cfg.n_steps

        # One chunk ahead: chunk k+1 is dispatched (asynchronously) before chunk k is
        # fetched and written, so the device is not idle while the host writes.
        pending = None
        for job in todo:
            runner = runners[program_of(job)][0]
            launched = (job, dispatch_job(runner, spec, job, chunk, sharding)
                        ._replace(traces=None))  # a traced program's traces stay on the device
            if pending is not None:
                done_steps += write(*pending)
            pending = launched
        if pending is not None:
            done_steps += write(*pending)
        bar.close()
        seconds = time.perf_counter() - t0
        table_path = _assemble(out, spec, chunk)
        # This run's wall time, compile and assembly included (of this process's share).
        store.write_json(out / "meta.json", {**meta, "wall_time_s": time.perf_counter() - start,
                                             "compile_s": compile_s, "programs": len(runners),
                                             "finished": table_path is not None})
    return SweepResult(out, table_path, spec.n_variants * len(spec.controllers), seconds,
                       done_steps / max(seconds - compile_s, 1e-9), recomputed, compile_s,
                       runners if traced else {})


def _write_rows(path: Path, spec: SweepSpec, job: Job, metrics: ro.Metrics,
                cfg: ro.LoopConfig) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    rows = np.arange(job.rows.start, job.rows.stop)
    table = spec.variants.rows(rows)
    cols = {"variant": rows, "controller": np.full(len(rows), job.controller, dtype=object)}
    cols.update({a: table[a] for a in list(spec.grid) + list(spec.random)})
    cols.update(metric_columns(metrics, cfg))
    arrow = pa.table({k: pa.array(list(v) if np.asarray(v).dtype == object else v)
                      for k, v in cols.items()})
    pq.write_table(arrow, path)


def _assemble(out: Path, spec: SweepSpec, chunk: int) -> Path | None:
    """Writes results.parquet from every chunk, one at a time, once all exist."""
    import pyarrow.parquet as pq

    files = [out / "chunks" / job.file for job in plan(spec, chunk)]
    if not all(store.chunk_is_valid(f)[0] for f in files):
        return None
    table_path = out / "results.parquet"

    def write(path: Path) -> None:
        writer = None
        for f in files:
            part = pq.read_table(f)
            if writer is None:
                writer = pq.ParquetWriter(path, part.schema)
            writer.write_table(part.cast(writer.schema))
        writer.close()

    store.write_atomic(table_path, write)
    return table_path


__all__ = ["Job", "MAX_TRACE_BYTES", "METRIC_COLUMNS", "STATUSES", "SweepResult", "check_size",
           "chunk_size", "chunk_values", "collect_job", "compile_runners", "dispatch_job",
           "first_jobs", "job_program", "make_chunk_runner", "metric_columns", "plan",
           "program_of", "projected_size", "run_job", "run_sweep", "runs_traced", "trace_bytes", "variant_sharding"]
