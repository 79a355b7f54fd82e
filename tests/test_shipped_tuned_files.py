"""Every shipped tuned file (`sweeps/paper/tuned_*.toml`, PID and MPC, found by glob)
meets its own spec's constraints on its own tuning variants, re-evaluated here by the
same final check that wrote it (`jaxmpc.tuning.screening.check`):

  * closed-loop spectral radius at the hold <= 1 - rho_margin (the spec's);
  * minimum cable tension >= the spec's floor over every variant's whole run (robot);
  * no divergence on any tuning variant;
  * the loss the file records is reproduced within the file's `repro_rtol` (XLA's
    reduction order and quantiser flips; docs/issue12.md "Reproducibility").

`tests/test_shipped_gains.py` checks the PID files on the paper's experiments too."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from jaxmpc.io.gains import read_gains
from jaxmpc.tuning import screening
from jaxmpc.tuning.search_run import build_problem, candidate_from_gains, load_search_spec

ROOT = Path(__file__).resolve().parents[1]
FILES = sorted((ROOT / "sweeps" / "paper").glob("tuned_*.toml"))


def test_every_task_has_both_controllers_tuned():
    names = {p.stem for p in FILES}
    for task in ("pendulum_velocity", "robot_position", "robot_velocity"):
        assert {f"tuned_pid_{task}", f"tuned_mpc_{task}"} <= names, task


@pytest.mark.parametrize("path", FILES, ids=[p.stem for p in FILES])
def test_shipped_file_meets_its_constraints_on_its_tuning_variants(path):
    s = load_search_spec(ROOT / read_gains(path, ignore_unknown=True).metadata["spec"])
    problem, _ = build_problem(s)
    gains = read_gains(path, problem.cfg.n_joints, ignore_unknown=True)
    meta = gains.metadata
    params, group = candidate_from_gains(problem.cfg, gains)
    ch = screening.check(problem, group, params)
    c = problem.constraints
    assert ch.rho <= c.rho_max, f"{path.name}: rho {ch.rho:.5f} > {c.rho_max}"
    assert not np.any(ch.diverged), f"{path.name}: diverged on {np.flatnonzero(ch.diverged)}"
    if problem.cfg.plant == "cable_robot":
        assert np.min(ch.min_tension) >= c.tension_floor, f"{path.name}: {ch.min_tension}"
    assert ch.feasible
    recorded = meta["criterion"]["loss"]
    assert ch.objective == pytest.approx(recorded, rel=meta["repro_rtol"]), path.name
