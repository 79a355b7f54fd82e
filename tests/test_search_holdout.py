"""Held-out variants and the tension margin of a search (jaxmpc.constraints).

The search holds `tension_floor + tension_margin` on its tuning variants, and with
`holdout` its final check also requires the floor and no divergence on variants
nothing was searched on. Fast: the pendulum on short windows (float64 from
conftest); the robot's tensions enter only through the pure `feasible`.
"""

from __future__ import annotations

import dataclasses
import tomllib

import numpy as np
import pytest

from jaxmpc import rollout as R, tuning
from jaxmpc.io.gains import read_gains
from jaxmpc.io.schema import SpecError
from jaxmpc.tuning import constraints as cons
from jaxmpc.tuning import search as S
from jaxmpc.tuning import search_run

from test_search import SPEC, _experiment

GAINS = {"kp": 30.0, "ki": 3000.0}  # a stable pendulum PI (rho 0.76 at the hold)

# |speed error| bound of these problems [rad/s]: the tracked steps are 0.5 and 1 rad/s,
# so a working PI stays far inside it, and a plant whose torque constant has the wrong
# sign (positive feedback) leaves it within the 0.5 s window.
ERROR_BOUND = 5.0


def _cfg():
    return R.LoopConfig(plant="pendulum", task="velocity", controller="pid", duration=0.5,
                        error_bound=ERROR_BOUND)


def _batch(payloads, flip=False):
    cfg = _cfg()
    base = R.default_scenario(cfg)._replace(reference=_experiment())
    batch, _ = tuning.make_variants(cfg, payloads=payloads, base=base)
    if flip:  # the truth's torque acts backwards: the loop runs away
        p = batch.plant
        batch = batch._replace(plant=dataclasses.replace(p, torque_constant=-p.torque_constant))
    return batch


def _problem(holdout=None, constraints=cons.Constraints()):
    space = {"kp": S.Range(0.1, 300.0), "ki": S.Range(1.0, 1e5)}
    return S.Problem(_cfg(), _batch([0.0, 0.05]), space, ({"anti_windup": "clamp"},),
                     constraints=constraints, fixed={"kd": 0.0, "tau_f": 0.0}, holdout=holdout)


def test_check_requires_the_constraints_on_the_held_out_variants():
    group = {"anti_windup": "clamp"}
    plain = S.check(_problem(), group, GAINS)
    assert plain.feasible and not np.any(plain.diverged)
    assert np.isnan(plain.holdout_objective) and plain.holdout_min_tension.size == 0
    # A held-out variant that runs away makes the same gains infeasible; without
    # `constraints.holdout` the held-out batch is not run at all.
    runaway = _batch([0.0], flip=True)
    held = S.check(_problem(runaway, cons.Constraints(holdout=True)), group, GAINS)
    assert not held.feasible and bool(held.holdout_diverged[0])
    assert held.objective == plain.objective  # the tuning variants' objective is unchanged
    ignored = S.check(_problem(runaway), group, GAINS)
    assert ignored.feasible and ignored.holdout_diverged.size == 0


def test_held_out_objective_equals_a_check_on_those_variants():
    # The held-out objective through the holdout path against the same variants checked
    # as a problem's tuning batch: the same compiled program on the same inputs (exact).
    group = {"anti_windup": "clamp"}
    other = _batch([0.1, 0.2])
    held = S.check(_problem(other, cons.Constraints(holdout=True)), group, GAINS)
    ref = S.check(dataclasses.replace(_problem(), batch=other), group, GAINS)
    assert held.feasible and held.holdout_objective == ref.objective
    np.testing.assert_array_equal(held.holdout_min_tension, ref.min_tension)


def test_tension_margin_raises_the_floor_on_the_tuning_variants_only():
    rho, div = np.array([0.5, 0.5]), np.array([False, False])
    tension = np.array([0.15, 0.30])  # N, worst over the tuning variants
    assert list(cons.feasible(cons.Constraints(), rho, tension, div)) == [True, True]
    c = cons.Constraints(tension_floor=0.1, tension_margin=0.15)
    assert c.tuning_tension_floor == pytest.approx(0.25)
    assert list(cons.feasible(c, rho, tension, div)) == [False, True]
    with pytest.raises(ValueError, match="tension_margin.*>= 0"):
        cons.Constraints(tension_margin=-0.1)
    with pytest.raises(ValueError, match="constraints.holdout.*without held-out variants"):
        _problem(None, cons.Constraints(holdout=True))


HOLDOUT = """
[holdout]
seed = 5
[holdout.grid]
"payload.mass" = [0.0, 0.05, 0.1]

[constraints]
holdout = true
tension_margin = 0.05
"""


def test_search_spec_with_held_out_variants_records_them(tmp_path):
    spec = tmp_path / "s.toml"
    spec.write_text(SPEC + HOLDOUT)
    s = search_run.load_search_spec(spec)
    prob, _ = search_run.build_problem(s)
    assert prob.n_variants == 1 and prob.n_holdout == 3
    out = search_run.run_search_spec(spec, tmp_path / "a", verbose=False)
    meta = tomllib.loads((tmp_path / "a" / "tuned.toml").read_text())["metadata"]
    c = meta["constraints"]
    assert c["holdout_variants"] == 3 and c["holdout_diverged_variants"] == 0
    assert c.get("tension_margin") is None  # the pendulum has no cables
    assert meta["criterion"]["holdout_loss"] == pytest.approx(out["holdout"]["loss"], rel=0)
    # The held-out loss is the check's on those variants (the file's gains, re-checked).
    params, group = search_run.candidate_from_gains(
        prob.cfg, read_gains(tmp_path / "a" / "tuned.toml", 1, ignore_unknown=True))
    again = S.check(prob, group, params)
    assert again.holdout_objective == pytest.approx(meta["criterion"]["holdout_loss"], rel=1e-12)
    # A bad margin is named with its range before anything compiles.
    spec.write_text(SPEC + HOLDOUT.replace("tension_margin = 0.05", "tension_margin = -0.05"))
    with pytest.raises(SpecError, match=r"constraints.tension_margin"):
        search_run.load_search_spec(spec)

