"""Vmapped, sharded, resumable parameter sweeps from TOML specs (`jaxmpc sweep`).

`spec` holds the schema and what a spec fixes for every variant; `run` plans the
chunks, checks the size, runs them and stores them safely. The variant vocabulary
(every axis name) is `jaxmpc.variants`.

Example:
    >>> from jaxmpc import sweep
    >>> spec = sweep.load_spec("sweeps/demo_pendulum.toml")
    >>> result = sweep.run_sweep(spec, "results/demo_pendulum")
    >>> metrics, variant = sweep.replay("results/demo_pendulum", row=3)  # with traces

`replay` (the function) re-runs one row exactly; the module `jaxmpc.sweep.replay`
(import its names with `from jaxmpc.sweep.replay import Replayer`) has the rest.
"""

from jaxmpc.sweep.run import (METRIC_COLUMNS, STATUSES, Job, SweepResult, check_size, chunk_size,
                              chunk_values, make_chunk_runner, metric_columns, plan,
                              program_key, projected_size, run_job, run_sweep, variant_sharding)
from jaxmpc.sweep.spec import (STATIC_AXES, SweepSpec, base_scenario, build_scenario,
                               describe_gains, load_spec, loop_config, parameter_names,
                               parse_spec, variant_table)
from jaxmpc.sweep.replay import Replay, Replayer, ReplayMismatch, replay

__all__ = [
    "Job", "METRIC_COLUMNS", "Replay", "ReplayMismatch", "Replayer", "STATIC_AXES", "STATUSES",
    "SweepResult", "SweepSpec", "base_scenario", "build_scenario", "check_size", "chunk_size",
    "chunk_values", "describe_gains", "load_spec", "loop_config", "make_chunk_runner",
    "metric_columns", "parameter_names", "parse_spec", "plan", "program_key", "projected_size",
    "replay",
    "run_job", "run_sweep", "variant_sharding", "variant_table",
]
