"""Rankings honour the flags: no "best" comes from a flagged run.

A run is flagged (`jaxmpc.sweep` status) when it diverged, pushed a cable
(min tension < 0: slack_cable) or its forward kinematics did not converge.
Checked here:
  * `tuning.tune`'s integer H_p check (built on `tuning.hp_sweep`) and
    `tuning.best_horizon` (the best-H_p selection of `run_tune_spec`, on
    `tuning.evaluate_hp_grid`) never return a flagged horizon, even when the
    loss itself prefers it: the loss here *rewards* divergence (a negative
    divergence penalty), so only the flags keep that horizon out;
  * `report.summary` and the report's plots take medians and means over the
    ok rows only, and the table says so.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

from jaxmpc import report, tuning
from jaxmpc import rollout as ro

HPS = np.arange(1.0, 9.0)
# Pendulum velocity MPC, model inertia 2x the truth, steps 0.5 -> 1 rad/s:
# H_p = 1 chatters to a 0.536 rad/s error (the others peak at the 0.5 rad/s
# step itself), so a 0.52 rad/s bound makes H_p = 1, and only it, diverge.
BOUND = 0.52  # [rad/s]
REWARD = tuning.LossWeights(divergence_penalty=-1e3)  # divergence lowers the loss


def _case():
    cfg = ro.LoopConfig(plant="pendulum", task="velocity", controller="mpc", duration=0.3,
                        error_bound=BOUND)
    sc = ro.default_scenario(cfg, Hp=6.0)
    exp = dataclasses.replace(sc.reference, velocity_steps=jnp.asarray([0.5, 1.0]),
                              step_duration=jnp.asarray(0.15))
    model = dataclasses.replace(sc.model, inertia_pivot=2.0 * sc.model.inertia_pivot)
    return cfg, sc._replace(reference=exp, model=model)


def test_hp_sweep_flags_and_tune_check_skip_the_flagged_horizon():
    cfg, sc = _case()
    values, flags = tuning.hp_sweep(cfg, sc, HPS, REWARD, return_flags=True)
    assert flags.tolist() == [True] + [False] * 7
    assert int(np.argmin(values)) == 0  # the loss alone would pick the diverged H_p = 1
    result = tuning.tune(cfg, sc, steps=0, loss=REWARD, hp_check=(1, 8))
    check = result.hp_check
    assert check["best"] != 1.0 and not check["all_flagged"]
    assert not check["flagged"][int(check["best"]) - 1]
    assert check["best"] == float(HPS[1:][np.argmin(values[1:])])
    assert result.hp == check["best"] or not check["rounded_flagged"]


def test_best_horizon_of_the_tune_spec_skips_flagged_horizons():
    cfg, sc = _case()
    batch = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), sc)
    grid = tuning.evaluate_hp_grid(cfg, batch, HPS, loss=REWARD)
    assert grid["flagged"][:, 0].tolist() == [True] + [False] * 7
    hp, ib, all_flagged = tuning.best_horizon(HPS, grid, n_train=2)
    assert hp != 1.0 and not grid["flagged"][ib].any() and not all_flagged
    assert ib == 1 + int(np.argmin(grid["loss"][1:, 0]))


def test_best_unflagged_rules():
    assert tuning.best_unflagged([3.0, 1.0, 2.0], [False, True, False]) == (2, False)
    assert tuning.best_unflagged([3.0, 1.0], [True, True]) == (1, True)
    # slack_cable and fk_not_converged flag a horizon as diverged does
    grid = dict(loss=np.array([[0.1, 0.1], [0.5, 0.5], [0.3, 9.0]]),
                flagged=np.array([[False, True], [False, False], [False, False]]))
    # H_p 1 is flagged on a tuning variant (column 1); columns past n_train don't count
    assert tuning.best_horizon([1.0, 2.0, 3.0], grid, n_train=2)[0] == 2.0
    assert tuning.best_horizon([1.0, 2.0, 3.0], grid, n_train=1)[0] == 1.0


def _results_table():
    rows = []
    for i, status in enumerate(["ok", "ok", "ok", "diverged", "slack_cable", "fk_not_converged"]):
        bad = status != "ok"
        rows.append(dict(variant=i, controller="mpc", status=status, Hp=float(1 + i % 3),
                         diverged=status == "diverged", sse=1.0,
                         rms_error=1e3 if bad else 0.1 * (i + 1), max_error=1e3 if bad else 0.2,
                         rms_error_worst=0.1, overshoot=1e3 if bad else 0.01,
                         settling_time=1e3 if bad else 0.1, rms_current=1e3 if bad else 1.0,
                         rms_du=1e3 if bad else 0.5, min_tension=-5.0 if bad else 0.4,
                         max_fk_residual=0.0, **{"model.mass": 0.1 * (i % 2)}))
    return pd.DataFrame(rows)


def test_report_summary_excludes_every_flagged_row():
    df = _results_table()
    text = report.summary(df)
    header, row = text.splitlines()[0].split(), text.splitlines()[1].split()
    values = dict(zip(header[6:], (float(x) for x in row[6:])))
    ok = df[df["status"] == "ok"]
    for m in report.METRICS:
        assert values[m] == pytest.approx(float(np.median(ok[m])), rel=1e-3), m
    assert row[1:6] == ["6", "3", "1", "1", "1"]  # the flagged rows are still counted
    assert "slack_cable" in text and "fk_not_converged" in text and "excluded" in text


def test_report_plots_use_only_ok_rows(tmp_path):
    """The plots' means go through `report.usable` (status "ok" only)."""
    df = _results_table()
    assert report.usable(df)["status"].tolist() == ["ok"] * 3
    paths = report.plots(df, tmp_path)
    assert paths and all(p.exists() for p in paths)
