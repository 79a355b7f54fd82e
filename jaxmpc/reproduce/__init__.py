"""The seed paper's experiments, run with one command (`jaxmpc reproduce`).

Reads the experiment specs in `sweeps/paper/` (fig2_pendulum.toml,
fig4_robot_velocity.toml, fig5_robot_position.toml), runs each experiment under
the closed-form MPC and under a PID, and writes to the output folder
(default `results/paper/`):

  fig2_pendulum.png        Fig. 2: pendulum speed under velocity steps, MPC vs PID.
  fig4_robot_velocity.png  Fig. 4: robot joint-velocity error and currents.
  fig5_robot_position.png  Fig. 5: robot joint-position error and currents.
  fig6_pid_overshoot.png   Fig. 6: one motor's position at the end of the move.
  table.md                 the results table, Table I and the findings (also printed).
  experiments.csv, timing.csv, summary.json   the same numbers, machine-readable.

Rooms: `spec` (the experiment specs and gains files), `experiments` (one
experiment: MPC, PID from a tuned file or a grid search), `findings` (the
paper's three claims, judged), `timing` (Table I), `report` (tables, CSV, JSON),
`run` (the `reproduce()` driver and the command); the figures are
`jaxmpc.plots.reproduce`.

Example:
    $ jaxmpc reproduce --out results/paper
    $ jaxmpc reproduce --quick --out /tmp/smoke     # short smoke version
"""

from jaxmpc.plots.reproduce import plot_overshoot, plot_pendulum, plot_robot
from jaxmpc.reproduce.experiments import (FAST_COMPILE, compile_jit, grid_axes, grid_search,
                                          loop_config, run_experiment, scenario)
from jaxmpc.reproduce.findings import findings, gravity_error_fit, peak_beyond_final, summarize
from jaxmpc.reproduce.report import experiment_rows, format_table
from jaxmpc.reproduce.run import add_reproduce_arguments, main_reproduce, reproduce
from jaxmpc.reproduce.spec import (DEFAULT_SPECS_DIR, SPEC_FILES, ExperimentSpec, GridSpec,
                                   load_gains_file, load_spec, load_specs, parse_spec)
from jaxmpc.reproduce.timing import PAPER_TIMING_US, control_step_functions, time_control_steps

__all__ = [
    # spec
    "DEFAULT_SPECS_DIR", "ExperimentSpec", "GridSpec", "SPEC_FILES", "load_gains_file",
    "load_spec", "load_specs", "parse_spec",
    # experiments, findings
    "FAST_COMPILE", "compile_jit", "grid_axes", "grid_search", "loop_config", "run_experiment",
    "scenario", "findings", "gravity_error_fit", "peak_beyond_final", "summarize",
    # timing, report, run, plots
    "PAPER_TIMING_US", "control_step_functions", "time_control_steps", "experiment_rows",
    "format_table", "add_reproduce_arguments", "main_reproduce", "reproduce",
    "plot_overshoot", "plot_pendulum", "plot_robot",
]
