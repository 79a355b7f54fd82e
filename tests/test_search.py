"""Global screening + constrained refinement (jaxmpc.search, jaxmpc.constraints).

Fast: the pendulum on short windows (float64 from conftest). The shipped gains
files are checked from what they record (cheap), and the pendulum ones are
re-evaluated; the robot re-evaluation compiles the robot's rollout and
Jacobian (minutes on two cores) and runs only with JAXMPC_SLOW=1.
"""

from __future__ import annotations

import argparse
import functools
import os
import tomllib
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmpc import pid, rollout as R, tuning
from jaxmpc.io.gains import read_gains
from jaxmpc.tuning import constraints as cons
from jaxmpc.tuning import search as S
from jaxmpc.tuning import search_run

ROOT = Path(__file__).resolve().parents[1]
SWEEPS = ROOT / "sweeps"

# A screened objective and a single rollout of the same candidate run the same
# float64 arithmetic, vmapped or not; XLA may fuse the two graphs differently,
# which moves the sse by rounding only (1e-12 relative), unless a rounding flip
# moves an encoder count (none on this unsaturated, noise-free 0.5 s run).
SCREEN_RTOL = 1e-9


def _experiment():
    e = R.default_scenario(R.LoopConfig(plant="pendulum", task="velocity")).reference
    return e.__class__(horizon_velocity=e.horizon_velocity,
                       velocity_steps=jnp.asarray([0.5, 1.0], e.velocity_steps.dtype),
                       step_duration=jnp.asarray(0.25, e.step_duration.dtype))


def _problem(duration=0.5, groups=({"anti_windup": "clamp"},), constraints=cons.Constraints(),
             quantize=True):
    cfg = R.LoopConfig(plant="pendulum", task="velocity", controller="pid", duration=duration,
                       quantize=quantize)
    base = R.default_scenario(cfg)._replace(reference=_experiment())
    batch, _ = tuning.make_variants(cfg, payloads=[0.0, 0.05], base=base)
    space = {"kp": S.Range(0.1, 300.0), "ki": S.Range(1.0, 1e5)}
    return S.Problem(cfg, batch, space, groups, constraints=constraints,
                     fixed={"kd": 0.0, "tau_f": 0.0})


def test_screen_equals_per_candidate_rollouts():
    prob = _problem()
    group = prob.groups[0]
    cands = S.sobol(prob.space, ("kp", "ki"), 8, seed=3)
    res = S.screen(prob, group, cands, rho=True)
    cfg = prob.group_cfg(group)
    for i in range(8):
        losses, rhos = [], []
        for v in range(prob.n_variants):
            sc = jax.tree_util.tree_map(lambda x: x[v], prob.batch)
            g = sc.pid._replace(kp=jnp.full(1, cands["kp"][i]), ki=jnp.full(1, cands["ki"][i]),
                                kd=jnp.zeros(1), tau_f=jnp.zeros(1))
            sc = sc._replace(pid=g)
            m = R.rollout(cfg, sc)
            losses.append(float(m.sse))
            rhos.append(float(cons.rho_of(cfg, sc)))
            np.testing.assert_allclose(res.min_tension[i, v], float(m.min_tension))
            assert bool(res.diverged[i, v]) == bool(m.diverged)
        np.testing.assert_allclose(res.loss[i], losses, rtol=SCREEN_RTOL)
        np.testing.assert_allclose(res.objective[i], np.mean(losses), rtol=SCREEN_RTOL)
        np.testing.assert_allclose(res.rho[i], max(rhos), rtol=1e-9)


def test_rho_matches_stability_module():
    from jaxmpc import stability as st

    cfg = R.LoopConfig(plant="pendulum", task="velocity", controller="pid", quantize=False)
    sc = R.default_scenario(cfg)
    lin = st.linearise(cfg, sc)
    ref, _ = st.spectral_radius(np.asarray(lin.J), drop=1)
    np.testing.assert_allclose(float(cons.rho_of(cfg, sc)), float(ref), rtol=1e-9)


def test_range_to_unit_inverts_from_unit():
    # Log and linear ranges; exact up to float64 rounding of log/exp (1e-12).
    u = np.linspace(0.0, 1.0, 11)
    for r in (S.Range(1e-3, 30.0), S.Range(-2.0, 5.0, log=False)):
        np.testing.assert_allclose(r.to_unit(r.from_unit(u)), u, atol=1e-12)


def test_host_eigvals_match_xla_under_jit_and_vmap():
    # The GPU path of `eigvals` (NumPy on the host, through a callback) against XLA's CPU
    # kernel, batched as the screening batches it. Both are LAPACK's geev on the same
    # float64 input; 1e-12 allows for a different ordering of its floating-point work.
    J = jax.random.normal(jax.random.PRNGKey(0), (4, 3, 12, 12), jnp.float64)
    ours = jax.jit(jax.vmap(jax.vmap(cons._host_eigvals)))(J)
    xla = jax.jit(jax.vmap(jax.vmap(cons.eigvals)))(J)
    np.testing.assert_allclose(np.sort_complex(np.asarray(ours)), np.sort_complex(np.asarray(xla)),
                               atol=1e-12)
    assert jax.jit(cons._host_eigvals)(J[0, 0].astype(jnp.float32)).dtype == jnp.complex64


def test_screen_rho_on_the_host_equals_rho_in_graph():
    # screen_rho (Jacobians from the graph, eigenvalues on the host) against the in-graph
    # rho the refinement's rejection test uses, on a velocity task (drop = 1): the same
    # float64 Jacobian and geev, so 1e-12.
    prob = _problem()
    group = prob.groups[0]
    cands = {"kp": np.array([1.0, 10.0, 100.0]), "ki": np.array([10.0, 300.0, 3e4])}
    host = S.screen_rho(prob, group, cands)
    cfg = prob.group_cfg(group).replace(quantize=False, checkpoint=False)
    fixed = tuple(sorted((k, float(v)) for k, v in prob.fixed.items()))
    graph = np.asarray(S.rho_fn(cfg, ("ki", "kp"), fixed)(S.as_arrays(cands, jnp.float64),
                                                            prob.batch))
    np.testing.assert_allclose(host, graph, rtol=1e-12)


@functools.lru_cache(maxsize=1)
def _smooth_pi_problem():
    """(pendulum PI problem with exact encoders, the best stable point of a dense
    48 x 48 log grid over its ranges: the reference optimum)."""
    prob = _problem(constraints=cons.Constraints(rho_margin=0.0, tension_floor=-np.inf),
                    quantize=False)
    g = np.exp(np.linspace(np.log(0.1), np.log(300.0), 48))
    h = np.exp(np.linspace(np.log(1.0), np.log(1e5), 48))
    KP, KI = np.meshgrid(g, h, indexing="ij")
    grid = S.screen(prob, prob.groups[0], {"kp": KP.ravel(), "ki": KI.ravel()}, rho=True)
    return prob, float(np.min(grid.objective[grid.feasible]))  # stable, no divergence


def test_search_finds_known_optimum_from_bad_start():
    """Pendulum PI, 0.5 s window, exact encoders (a smooth loss: with quantised
    encoders it is piecewise constant at the 1e-2 level, and "the optimum" is
    not defined to 0.1 %): a dense 48 x 48 log grid of the stable points is
    the reference optimum. From the bad start (kp = 0.2, ki = 2) the gradient
    tuner alone stays far off; the search reaches the grid's optimum."""
    prob, grid_best = _smooth_pi_problem()
    group = prob.groups[0]
    bad = {"kp": 0.2, "ki": 2.0}
    bad_loss = S.check(prob, group, bad).objective
    assert bad_loss > 5 * grid_best
    cfg = prob.group_cfg(group)
    start = tuning.tune(cfg, prob.batch, tunable=("kp", "ki"), gains=pid.PIDGains(
        jnp.full(1, 0.2), jnp.full(1, 2.0), jnp.zeros(1), jnp.zeros(1), jnp.zeros(1)),
        steps=10, learning_rate=0.1)
    assert start.loss > 1.5 * grid_best  # the local tuner from the bad start stays far off

    out = S.search(prob, S.Budget(n_screen=256, top_k=2, refine_groups=1, steps=10),
                   initial=bad, initial_group=group, verbose=False)
    assert out.best.loss <= 1.001 * grid_best
    assert out.initial.objective == pytest.approx(bad_loss)
    assert out.check.feasible and out.check.rho < 1
    assert not out.edges, out.edges
    b = out.budget
    assert b["screen_candidates"] == 256 and b["gradient_evaluations"] == 11 * 2 * 2
    assert b["rollouts"] >= 256 * 2


def test_cmaes_local_search_finds_the_known_optimum_without_gradients():
    """Budget.local = "cmaes": from a coarse screen (16 points), CMA-ES generations
    of 8 alone (no gradient steps) reach the dense grid's optimum, spending exactly
    local_rounds x n_screen evaluations."""
    prob, grid_best = _smooth_pi_problem()
    group = prob.groups[0]
    budget = S.Budget(n_screen=16, top_k=2, refine_groups=1, steps=0, local_rounds=8,
                      local="cmaes", local_population=8)
    sr = S.screen(prob, group, S.sobol(prob.space, ("kp", "ki"), 16, seed=0), rho=True)
    gens = S.LOCAL["cmaes"](prob, group, ("kp", "ki"), sr, budget, seed=0)
    assert [g.objective.shape[0] for g in gens] == [8] * 16
    out = S.search(prob, budget, verbose=False)
    assert out.best.loss <= 1.001 * grid_best
    assert out.check.feasible and out.budget["gradient_evaluations"] == 0
    with pytest.raises(ValueError, match="budget.local"):
        S.Budget(local="nelder-mead")


def test_constraints_reject_unstable_candidates():
    prob = _problem(constraints=cons.Constraints(rho_margin=0.12))  # rho <= 0.88: binding
    res = S.screen(prob, prob.groups[0], S.sobol(prob.space, ("kp", "ki"), 64, seed=0),
                   rho=True)
    assert np.all(res.rho[res.feasible] <= 0.88)
    assert np.any(~res.feasible)
    out = S.search(prob, S.Budget(n_screen=64, top_k=2, refine_groups=1, steps=4),
                   verbose=False)
    assert out.check.rho <= 0.88 and out.check.feasible


def test_ranges_edges_and_groups():
    r = S.Range(1.0, 100.0)
    assert r.at_edge(1.01) == "lo" and r.at_edge(99.0) == "hi" and r.at_edge(10.0) is None
    assert np.all((r.from_unit(np.linspace(0, 1, 11)) >= 1) & (r.from_unit(np.linspace(0, 1, 11)) <= 100))
    g = S.expand_groups({"reference": ["linear", "preview"], "Hc": ["none", 2]})
    assert {"reference": "preview", "Hc": 2} not in g and len(g) == 3
    c = S.sobol({"kp": r, "ki": r}, ("kp", "ki"), 100, seed=0)
    assert c["kp"].shape == (128,)
    np.testing.assert_array_equal(c["kp"], S.sobol({"kp": r, "ki": r}, ("kp", "ki"), 100,
                                                   seed=0)["kp"])


SPEC = """
[tune]
plant = "pendulum"
task = "velocity"
controller = "pid"
duration = 0.5
quantize = true
dtype = "float64"
install = "gains/tuned.toml"

[variants]
seed = 0
[variants.grid]
"payload.mass" = [0.0]

[search]
kp = [0.1, 300.0]
ki = [1.0, 1.0e5]
fixed = {kd = 0.0}

[budget]
n_screen = 64
top_k = 2
refine_groups = 1
steps = 3
"""


def test_search_spec_writes_output_folder_only_and_reproduces(tmp_path):
    spec = tmp_path / "s.toml"
    spec.write_text(SPEC)
    a = search_run.run_search_spec(spec, tmp_path / "a", verbose=False)
    assert not (tmp_path / "gains" / "tuned.toml").exists()  # never installed silently
    b = search_run.run_search_spec(spec, tmp_path / "b", install=True, verbose=False)
    installed = tmp_path / "gains" / "tuned.toml"
    assert installed.exists() and b["installed"] == str(installed)
    # Bit for bit on this machine (wall times aside).
    assert search_run.same_result(tmp_path / "a" / "tuned.toml", installed)
    gains = read_gains(installed, 1)  # the one gains reader accepts the file
    meta = tomllib.loads(installed.read_text())["metadata"]
    assert meta["constraints"]["rho"] <= meta["constraints"]["rho_max"]
    assert meta["budget"]["rollouts"] > 0 and "wall_s_total" in meta["budget"]
    assert meta["criterion"]["settled_at_window_end"] is True
    # No held-out check asked for: the file has the keys it always had (older files
    # stay comparable; tests/test_search_holdout.py has the other case).
    assert "holdout_variants" not in meta["constraints"] and "holdout_loss" not in meta["criterion"]
    np.testing.assert_allclose(gains.pid["kp"], a["best"]["params"]["kp"])
    # The CLI: same spec and folder again is cached; a typo is named, with a suggestion.
    parser = argparse.ArgumentParser()
    tuning.add_tune_arguments(parser)
    assert tuning.main_tune(parser.parse_args([str(spec), "--out", str(tmp_path / "a"), "-q"])) == 0
    spec.write_text(SPEC.replace("top_k = 2", "topk = 2"))
    with pytest.raises(ValueError, match=r"budget.topk.*did you mean 'top_k'"):
        search_run.load_search_spec(spec)
    spec.write_text(SPEC.replace("ki = [1.0, 1.0e5]", "kii = [1.0, 1.0e5]"))
    with pytest.raises(ValueError, match=r"search.kii.*did you mean 'ki'"):
        search_run.load_search_spec(spec)


def test_tune_progress_never_increases():
    prob = _problem()
    cfg = prob.group_cfg(prob.groups[0])
    seen = []
    tuning.tune(cfg, prob.batch, tunable=("kp", "ki"), steps=8, starts=3, spread=1.0,
                learning_rate=0.5, callback=lambda it, values, best: seen.append(best))
    assert np.all(np.diff(seen) <= 0)


def _shipped():
    out = []
    for spec in sorted(SWEEPS.glob("tune_*.toml")):
        if not search_run.has_search(spec):
            continue
        t = tomllib.loads(spec.read_text())["tune"]
        out.append((spec, spec.parent / t["install"]))
    return out


# Shipped files whose window ends outside the settling band, and why that is not a loss
# window cut short in the controller's favour: the error is a steady offset that the loss
# keeps counting (a longer window only raises this controller's loss).
STEADY_OFFSET: dict[str, str] = {}  # none since the general MPC (H_c = 2) won the robot velocity


def test_every_task_has_both_controllers_tuned():
    installed = {g.name for _, g in _shipped() if g.exists()}
    for task in ("pendulum_velocity", "robot_position", "robot_velocity"):
        assert {f"tuned_pid_{task}.toml", f"tuned_mpc_{task}.toml"} <= installed, task


@pytest.mark.parametrize("spec, gains", _shipped(), ids=lambda p: Path(p).name)
def test_shipped_gains_satisfy_constraints(spec, gains):
    """Every shipped tuned file records rho < 1 - margin, tension above the floor
    (robot), no diverged variant and a window that ends settled; the pendulum's
    are re-evaluated here (the robot's with JAXMPC_SLOW=1)."""
    if not gains.exists() or "constraints" not in tomllib.loads(gains.read_text()).get(
            "metadata", {}):
        pytest.skip(f"{gains.name}: not produced by this search yet "
                    f"(run: jaxmpc tune {spec.relative_to(ROOT)} --install)")
    tree = tomllib.loads(gains.read_text())
    meta = tree["metadata"]
    c = meta["constraints"]
    assert c["feasible"] and c["rho"] <= c["rho_max"] < 1 and c["diverged_variants"] == 0
    if meta["plant"] == "cable_robot":
        assert c["min_tension"] >= c["tension_floor"] > 0
    # The window ends after the transient: the error at the end is inside the settling
    # band. (`settled_at_window_end` also asks the true speed to be below 0.5 rad/s; the
    # robot position PID ends in a quantisation limit cycle of ~1 mrad at up to 0.66
    # rad/s, recorded as settled = false: see docs/issue12.md.) The one known exception
    # is named, with its reason, in STEADY_OFFSET.
    band = 0.02 if meta["task"] == "position" else 0.5
    if gains.name in STEADY_OFFSET:
        assert meta["criterion"]["end_error"] > band, f"{gains.name} settles now: drop the exception"
    else:
        assert meta["criterion"]["end_error"] <= band
    read_gains(gains)  # the one gains reader accepts it
    if meta["plant"] == "cable_robot" and not os.environ.get("JAXMPC_SLOW"):
        return
    s = search_run.load_search_spec(spec)
    prob, _ = search_run.build_problem(s)
    params, group = search_run.candidate_from_gains(
        prob.cfg, read_gains(gains, prob.cfg.n_joints, ignore_unknown=True))
    ch = S.check(prob, group, params)
    assert ch.rho <= c["rho_max"] and not np.any(ch.diverged)
    assert ch.end_error == pytest.approx(meta["criterion"]["end_error"], rel=0.5, abs=2e-3)
    assert np.min(ch.min_tension) >= s["constraints"].tension_floor
    # The recorded loss within the file's own tolerance (float32 tuning, float64 here).
    assert ch.objective == pytest.approx(meta["criterion"]["loss"], rel=meta["repro_rtol"])
