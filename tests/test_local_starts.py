"""The local phase's multi-start CMA-ES (`Budget.local = "cmaes_starts"`) on a problem
with two basins and a thin feasible set, where the single-start CMA-ES ("cmaes") stays
in the first basin (the ninth robot position search, docs/issue12.md).

The problem is analytic (no simulator): `search.screen` is replaced by a function of
the unit square, so the test checks the search logic alone, in milliseconds.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from jaxmpc.tuning import constraints as cons
from jaxmpc.tuning import search as S

A = np.array([0.2, 0.25])       # the wide, shallow basin: loss 1 at its centre
B = np.array([0.8, 0.7])        # the narrow, deep one: loss 0.5 at its centre
RADIUS = 0.12                   # each basin is feasible within this distance only
NAMES = ("x", "y")


def _loss_and_distance(u: np.ndarray):
    """(K,) loss and (K,) distance outside the feasible discs (0 inside)."""
    da, db = np.linalg.norm(u - A, axis=1), np.linalg.norm(u - B, axis=1)
    loss = np.minimum(1.0 + da ** 2, 0.5 + 100.0 * db ** 2)
    return loss, np.maximum(np.minimum(da, db) - RADIUS, 0.0)


def _fake_screen(problem, group, cands, rho=True):
    u = np.stack([np.asarray(cands[k], float) for k in NAMES], axis=1)
    loss, out = _loss_and_distance(u)
    K = len(u)
    rho_v = np.where(out > 0, 1.0 + out, 0.5)       # infeasible by rho, by distance
    return S.ScreenResult(
        params={k: np.asarray(cands[k], float) for k in NAMES}, objective=loss,
        loss=loss[:, None], sse=loss[:, None], min_tension=np.full((K, 1), np.inf),
        diverged=np.zeros((K, 1), bool), rho=rho_v, feasible=rho_v <= problem.constraints.rho_max,
        wall_s=0.0, compile_s=0.0)


@pytest.fixture
def two_basins(monkeypatch):
    monkeypatch.setattr(S, "screen", _fake_screen)
    problem = SimpleNamespace(space={k: S.Range(0.0, 1.0, log=False) for k in NAMES},
                              constraints=cons.Constraints())
    # The global screen: A's centre (loss 1.0, the best) and B's rim (loss 1.81), the
    # rest infeasible; B is 0.5 away from A in max-norm, farther than any CMA-ES step.
    screened = {"x": np.array([A[0], B[0] + 0.09, 0.5, 0.9]),
                "y": np.array([A[1], B[1], 0.9, 0.1])}
    return problem, _fake_screen(problem, {}, screened)


def _best(rounds):
    return min(float(np.min(S._feasible_objective(r))) for r in rounds)


def test_single_start_cmaes_stays_in_the_first_basin(two_basins):
    problem, sr = two_basins
    budget = S.Budget(local="cmaes", local_rounds=64, local_population=8)
    rounds = S.LOCAL["cmaes"](problem, {}, NAMES, sr, budget, seed=0)
    assert _best(rounds) >= 1.0 - 1e-12        # A's centre is the best it finds


def test_multi_start_cmaes_finds_the_deep_basin_at_the_same_budget(two_basins):
    problem, sr = two_basins
    budget = S.Budget(local="cmaes_starts", local_rounds=64, local_population=8, local_starts=3)
    rounds = S.LOCAL["cmaes_starts"](problem, {}, NAMES, sr, budget, seed=0)
    # Converged to B's centre (loss 0.5): within 1e-3 (CMA-ES's stopping tolerances
    # stop it far closer; the bound only needs to exclude basin A and B's rim).
    assert _best(rounds) < 0.5 + 1e-3
    assert sum(r.objective.shape[0] for r in rounds) <= 64 * 4      # local_rounds x K


def test_random_starts_reach_the_deep_basin_by_the_breach_ranking(two_basins):
    """With A's centre the only feasible screened point, the other two runs start at
    random means. Ranked by how far they break rho they find the feasible set, and one
    ends in B's basin: below 1.0, which no point of A's disc reaches."""
    problem, sr = two_basins
    keep = np.array([True, False, False, False])
    only_a = sr._replace(params={k: v[keep] for k, v in sr.params.items()},
                         objective=sr.objective[keep], loss=sr.loss[keep], sse=sr.sse[keep],
                         min_tension=sr.min_tension[keep], diverged=sr.diverged[keep],
                         rho=sr.rho[keep], feasible=sr.feasible[keep])
    budget = S.Budget(local="cmaes_starts", local_rounds=256, local_population=8,
                      local_starts=3)
    rounds = S.LOCAL["cmaes_starts"](problem, {}, NAMES, only_a, budget, seed=0)
    assert _best(rounds) < 1.0
    assert sum(r.objective.shape[0] for r in rounds) <= 256


def test_breach_ranking_is_finite_and_orders_the_infeasible(two_basins):
    """Feasible points keep their loss; infeasible ones rank above all of them, the
    farther from feasible the higher, and a NaN run (rho, tension) ranks finite and last."""
    problem, sr = two_basins
    bad = sr._replace(rho=np.array([0.5, 1.1, 1.3, np.nan]),
                      min_tension=np.array([[np.inf], [np.inf], [np.inf], [np.nan]]),
                      feasible=np.array([True, False, False, False]))
    r = S._cmaes_rank(problem, bad)
    assert np.all(np.isfinite(r)) and r[0] == bad.objective[0]
    assert r[0] < 1e30 <= r[1] < r[2] < r[3]


def test_distinct_starts_and_budget_validation():
    U = np.array([[0.0, 0.0], [0.1, 0.05], [0.5, 0.0], [0.55, 0.1]])
    assert S.distinct_starts(U, [0, 1, 2, 3], 0.15) == [0, 2]
    with pytest.raises(ValueError, match="budget.local_starts"):
        S.Budget(local="cmaes_starts", local_starts=0)
