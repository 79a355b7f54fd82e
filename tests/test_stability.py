"""The closed-loop linearisation (jaxmpc.stability), float64.

Fast cases run on the pendulum (its loop compiles in a few seconds). One
robot case runs in the default suite with XLA's optimisation turned down
(`tests/fastjit.py`: the Jacobian compiles in ~15-40 s instead of ~55 s);
the other robot case (full optimisation) is opt-in with JAXMPC_SLOW=1.

The reference-preview laws themselves are checked in tests/test_mpc.py:
`test_preview_laws_are_lstsq_minimisers` (the preview laws equal the numpy
least-squares minimiser with a true, nonlinear future reference, n = 1 and 6,
H_p = 1, 3, 14, 50) and `test_preview_reduces_to_closed_forms_on_linear_reference`
(equal to (30) and (19), both predictors). Here the controller built with
reference="preview" is checked against "linear" on a linear reference.
"""

import argparse
import dataclasses
import os
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

from jaxmpc import cable_robot, control, sensors, sweep
from jaxmpc import rollout as ro
from jaxmpc import stability as st

# Central differences of the float64 one-step map, absolute step 1e-6 on
# coordinates of order 1e-3..10: truncation h^2 |G'''| ~ 1e-12 and
# cancellation eps |G| / h ~ 1e-9, relative to max |J| ~ 1.
FD_RTOL = 1e-6
# Eigenvalues of the pendulum's 5x5 and 6x6 float64 Jacobians: rounding only.
EIG_ATOL = 1e-9

slow = pytest.mark.skipif(not os.environ.get("JAXMPC_SLOW"),
                          reason="robot Jacobian: ~45-75 s of CPU compile; set JAXMPC_SLOW=1")

PEND_VEL = ro.LoopConfig(plant="pendulum", task="velocity", controller="mpc", quantize=False)


def _pendulum(cfg, Hp=4.0, inertia_error=0.0, mass_error=0.0):
    sc = ro.default_scenario(cfg, Hp=Hp)
    model = dataclasses.replace(sc.model,
                                inertia_pivot=sc.model.inertia_pivot * (1 + inertia_error),
                                mass=sc.model.mass * (1 + mass_error))
    return sc._replace(model=model)


def _fd_jacobian(f, x, h=1e-6):
    cols = [(f(x + h * e) - f(x - h * e)) / (2 * h) for e in np.eye(x.shape[0])]
    return np.stack([np.asarray(c) for c in cols], axis=1)


@pytest.mark.parametrize("controller", ["mpc", "pid"])
def test_jacobian_matches_finite_differences(controller):
    cfg = PEND_VEL.replace(controller=controller)
    sc = _pendulum(cfg, Hp=3.0, inertia_error=0.3)
    G, x0, _, _ = st.one_step_map(cfg, sc, st.StabilityConfig())
    g = jax.jit(lambda x: G(x)[0])
    lin = jax.jit(partial(st.linearise, cfg))(sc)
    J = np.asarray(lin.J)
    assert J.dtype == np.float64 and J.shape == (x0.shape[0],) * 2
    J_fd = _fd_jacobian(g, np.asarray(x0))
    assert np.max(np.abs(J - J_fd)) <= FD_RTOL * np.max(np.abs(J))
    # lax.map over jvp columns is the same Jacobian as jax.jacfwd
    J_map = jax.jit(partial(st.linearise, cfg, scfg=st.StabilityConfig(jacobian="map")))(sc).J
    np.testing.assert_allclose(J_map, J, rtol=0, atol=1e-12 * np.max(np.abs(J)))


def test_spectral_radius_drops_the_modes_nearest_one():
    J = np.diag([1.0 + 1e-7, 0.5, -0.7, 0.2])
    rho, dom = st.spectral_radius(J)
    assert rho == pytest.approx(1.0 + 1e-7)
    rho, dom = st.spectral_radius(J, drop=1)
    assert rho == pytest.approx(0.7) and dom.real == pytest.approx(-0.7)
    rho, _ = st.spectral_radius(np.full((2, 2), np.nan))
    assert np.isnan(rho)


def test_velocity_task_has_one_marginal_position_mode_and_position_none():
    lin = jax.jit(partial(st.linearise, PEND_VEL))(_pendulum(PEND_VEL, Hp=4.0))
    lam = st.eigenvalues(lin.J)
    near = np.sort(np.abs(lam - 1.0))
    # The angle is not regulated by a velocity loop: one eigenvalue at 1, up to
    # the gravity stiffness m g l_c Ts^2 / M ~ 1.5e-4 (the only other one is
    # far from 1), and `drop_for` removes exactly that one.
    assert near[0] < 1e-3 < 0.1 < near[1]
    scfg = st.StabilityConfig()
    assert scfg.drop_for(PEND_VEL) == 1
    rho, _ = st.spectral_radius(lin.J, scfg.drop_for(PEND_VEL))
    rest = lam[np.argsort(np.abs(lam - 1.0))[1:]]
    assert rho == pytest.approx(np.max(np.abs(rest)), abs=EIG_ATOL)
    assert rho < 0.9
    pos = PEND_VEL.replace(task="position")
    assert scfg.drop_for(pos) == 0
    lam_pos = st.eigenvalues(jax.jit(partial(st.linearise, pos))(_pendulum(pos)).J)
    assert np.min(np.abs(lam_pos - 1.0)) > 1e-2  # a position loop regulates the angle


def test_operating_point_is_consistent():
    """At the pendulum's operating point the encoder's backward difference
    reads the operating speed, the current is inside its limit, and the
    gravity phase barely moves rho (the frozen-phase linearisation)."""
    sc = _pendulum(PEND_VEL, Hp=2.0, inertia_error=0.5)
    op = st.operating_point(PEND_VEL, sc, st.StabilityConfig(speed=4.0, phase=0.3))
    _, qd_m, _ = sensors.measure(op.state.encoder, op.state.plant.q, PEND_VEL.Ts)
    np.testing.assert_allclose(qd_m, [4.0], rtol=1e-12)
    np.testing.assert_allclose(op.next_state.plant.q - op.state.plant.q, [4.0 * PEND_VEL.Ts])
    rhos = []
    for phase in (0.0, np.pi / 2, np.pi):
        lin = jax.jit(partial(st.linearise, PEND_VEL,
                              scfg=st.StabilityConfig(phase=float(phase))))(sc)
        rhos.append(st.spectral_radius(lin.J, 1)[0])
        assert float(lin.u_margin) > 0
    assert np.ptp(rhos) < 1e-3


def test_newton_finds_the_offset_fixed_point_of_a_mismatched_hold():
    """Position hold of the pendulum at 0.5 rad with a 30 % model mass error:
    the nominal state is not a fixed point (the model's gravity is wrong, d
    settles at an offset); Newton's method finds it, and rho moves little.

    The plant's Coulomb friction is off here: at rest its tanh smoothing
    (v_c = 0.01 rad/s) is so stiff that the Jacobian depends on the speed the
    torque imbalance builds within one step (rho 0.69 vs 0.77), which is why
    the pendulum is linearised at speed by default."""
    cfg = PEND_VEL.replace(task="position")
    sc = _pendulum(cfg, Hp=6.0, mass_error=0.3)
    sc = sc._replace(plant=dataclasses.replace(sc.plant, coulomb_friction=0.0))
    nominal = st.StabilityConfig(speed=0.0, phase=0.5)
    newton = dataclasses.replace(nominal, fixed_point="newton", newton_iterations=4)
    a = st.linearise(cfg, sc, nominal)
    b = st.linearise(cfg, sc, newton)
    assert float(a.residual) > 1e-3
    assert float(b.residual) < 1e-10
    assert float(b.offset) > 1e-4  # the steady offset a constant model error leaves
    assert abs(st.spectral_radius(a.J)[0] - st.spectral_radius(b.J)[0]) < 1e-2
    with pytest.raises(ValueError, match="newton"):
        st.StabilityConfig(fixed_point="newton").method_for(PEND_VEL)  # velocity task


def _pendulum_spec(grid, controllers=("mpc",)):
    tree = {"sweep": dict(name="pend_stability", plant="pendulum", task="velocity",
                          duration=1.0, controllers=list(controllers)), "grid": grid}
    return sweep.parse_spec(tree)


def test_known_stable_and_unstable_pendulum_loops_fall_on_their_side_of_one():
    """Found by simulation (the nonlinear rollout turning at 4 rad/s, exact
    encoder, 1e-6 rad noise): velocity MPC at H_p = 1 with the model's inertia
    overestimated by 100 % ends in a saturated limit cycle; H_p = 4 with an
    exact model settles. The spectral radius puts them on either side of 1."""
    spec = _pendulum_spec({"Hp": [1.0, 4.0], "model.inertia_pivot": [0.0, 1.0]})
    rho = st.stability_map(spec)[0]
    obs = st.validate(spec, vcfg=st.ValidationConfig(duration=1.0, quantize=(False,)))[0]
    merged = obs.merge(rho[["variant", "controller", "rho", "predicted_unstable"]],
                       on=["variant", "controller"])
    unstable = merged[(merged["Hp"] == 1.0) & (merged["model.inertia_pivot"] == 1.0)].iloc[0]
    stable = merged[(merged["Hp"] == 4.0) & (merged["model.inertia_pivot"] == 0.0)].iloc[0]
    assert unstable["saturated_frac"] > 0.5 and unstable["unstable_observed"]
    assert stable["saturated_frac"] == 0.0 and not stable["unstable_observed"]
    assert unstable["rho"] > 1.2
    assert stable["rho"] < 0.8
    c = st.confusion(merged["predicted_unstable"], merged["unstable_observed"])
    assert c["fp"] == c["fn"] == 0 and c["tp"] + c["tn"] == 4


def test_preview_controller_equals_linear_on_a_linear_reference():
    """control.mpc_controller(reference="preview") against the published law
    on a ramp: r~(n) = r + (n - 1) dr is exactly the true future reference, so
    the two controllers give the same current."""
    cfg = ro.LoopConfig(plant="pendulum", task="position")
    sc = ro.default_scenario(cfg, Hp=7.0)
    obs = control.Observation(jnp.array([0.31]), jnp.array([2.2]), jnp.array([[6.02e-3]]),
                              jnp.array([0.05]))
    k = jnp.arange(cfg.hp_max + 1, dtype=jnp.float64)[:, None]
    pos = 0.3 + 4.0 * cfg.Ts * k
    target = control.Target(pos[0], jnp.array([4.0]), pos[1:], jnp.full((cfg.hp_max, 1), 4.0))
    outs = []
    for reference in ("linear", "preview"):
        c = ro.build_controller(cfg.replace(reference=reference), sc)
        state = c.init(obs, jnp.array([0.1]))._replace(y_pred=jnp.array([0.3095]))
        outs.append(c.update(state, obs, target)[0])
    np.testing.assert_allclose(outs[1], outs[0], rtol=1e-12)


def test_cli_writes_the_map_and_table(tmp_path):
    spec_path = tmp_path / "pend.toml"
    spec_path.write_text(
        '[sweep]\nname = "pend"\nplant = "pendulum"\ntask = "velocity"\nduration = 1.0\n'
        'controllers = ["mpc", "pid"]\n[grid]\nHp = [1, 2, 4]\n'
        '"model.inertia_pivot" = [0.0, 1.0]\n[stability]\nspeed = 3.0\n')
    args = st.add_stability_arguments(argparse.ArgumentParser()).parse_args(
        [str(spec_path), "--out", str(tmp_path / "out")])
    assert st.main_stability(args) == 0
    out = tmp_path / "out" / "pend_stability"
    for name in ("stability.parquet", "stability.csv", "summary.json",
                 "stability_map_model_inertia_pivot.png"):
        assert (out / name).exists(), name
    df = pd.read_parquet(out / "stability.parquet")
    assert len(df) == 12 and set(df["controller"]) == {"mpc", "pid"}
    # the PID has no model: its map is flat across the model's inertia error
    assert df[df["controller"] == "pid"]["rho"].nunique() == 1
    with pytest.raises(ValueError, match="stability.bogus"):
        spec_path.write_text(spec_path.read_text() + "bogus = 1\n")
        st.load_stability_spec(spec_path)


def test_quaternion_chart_is_exact_to_first_order():
    q_op = cable_robot.quat_normalize(jnp.array([0.9, 0.1, -0.2, 0.3]))
    rng = np.random.default_rng(0)
    for scale in (1e-3, 1e-5):
        phi = jnp.asarray(rng.normal(size=3) * scale)
        back = st.quat_log_local(st.quat_retract(phi, q_op), q_op)
        # 2 tan(|phi|/2) phi/|phi| - phi = |phi|^2 phi / 12 + ..., plus the
        # rounding of two quaternion products (a few 1e-16).
        assert np.max(np.abs(back - phi)) <= np.linalg.norm(phi) ** 3 / 6 + 1e-15


@slow
def test_robot_hold_known_stable_and_unstable():
    """Found by simulation (hold at the start pose, exact encoder, 1e-6 rad
    noise, `jaxmpc stability sweeps/stability_robot.toml --validate hold`):
    position MPC at H_p = 1 chatters at the current limit; H_p = 14 holds."""
    cfg = ro.LoopConfig(plant="cable_robot", task="position", controller="mpc", quantize=False)
    lin = jax.jit(jax.vmap(lambda hp: st.linearise(cfg, ro.default_scenario(cfg, Hp=hp))))(
        jnp.array([1.0, 14.0]))
    rho, _ = st.spectral_radius(lin.J)
    assert rho[0] > 1.5 and rho[1] < 0.95
    assert float(jnp.max(lin.residual)) < 1e-8  # exact model: the start is a fixed point


# ------------------------------------------- the robot, fast (default suite)

# The nominal state of a hold is an exact fixed point when the model errs only
# in inertia (gravity and the holding current are unchanged): rounding only.
HOLD_FIXED_POINT_TOL = 1e-10  # [tangent units]
# A stable hold driven by 1e-6 rad of angle noise keeps its error near the
# noise level; measured <= 5e-6 rad. An unstable one grows to the current
# limit (saturated in >= 10 % of the second half: `ValidationConfig`).
STABLE_HOLD_MAX_ERROR = 1e-4  # [rad]
SATURATION_FRACTION = 0.1
# (H_p, model inertia error, model pulley-inertia error): the nominal 2 -> 3
# boundary and a few mismatched variants on both sides of it.
ROBOT_VARIANTS = ((1.0, 0.0, 0.0), (2.0, 0.0, 0.0), (3.0, 0.0, 0.0), (14.0, 0.0, 0.0),
                  (2.0, 0.5, 0.0), (3.0, 0.5, 0.0), (2.0, 0.0, -0.5), (3.0, 0.0, 0.5))


def _robot_hold(cfg, hp, inertia_error, pulley_error):
    sc = ro.default_scenario(cfg, Hp=hp, noise_std=1e-6)
    model = dataclasses.replace(sc.model, inertia_diag=sc.model.inertia_diag * (1 + inertia_error),
                                pulley_inertia=sc.model.pulley_inertia * (1 + pulley_error))
    traj = dataclasses.replace(sc.reference, end=sc.reference.start)
    return sc._replace(model=model, reference=traj)


def test_robot_hold_stability_boundary_and_simulated_growth():
    """Position MPC holding the robot at its start pose, exact encoder:
    rho > 1 at H_p = 2 and < 1 at H_p = 3 (nominal model), and on every
    variant rho > 1 exactly when the simulated hold (1e-6 rad noise, 1 s)
    ends at the current limit: no false positive, no false negative."""
    from fastjit import compiled

    cfg = ro.LoopConfig(plant="cable_robot", task="position", controller="mpc", quantize=False)
    hp, ie, pe = (jnp.asarray(c) for c in zip(*ROBOT_VARIANTS))
    lin = compiled(jax.vmap(lambda *v: st.linearise(cfg, _robot_hold(cfg, *v))), hp, ie, pe)(
        hp, ie, pe)
    assert float(jnp.max(lin.residual)) < HOLD_FIXED_POINT_TOL
    rho, _ = st.spectral_radius(np.asarray(lin.J))
    assert rho[1] > 1.0 > rho[2]  # the nominal boundary: H_p = 2 unstable, 3 stable
    assert rho[0] > rho[1] and rho[3] < 1.0  # H_p = 1 worse still; the paper's 14 stable
    rcfg = cfg.replace(duration=1.0, traces=True)
    m = compiled(jax.vmap(lambda *v: ro.rollout(rcfg, _robot_hold(rcfg, *v))), hp, ie, pe)(
        hp, ie, pe)
    u = np.asarray(m.traces.u)
    half = u.shape[1] // 2
    saturated = np.mean(np.any(np.abs(u[:, half:]) >= 10.0 * (1 - 1e-6), axis=-1), axis=-1)
    observed = np.asarray(m.diverged) | (saturated >= SATURATION_FRACTION)
    c = st.confusion(rho > 1.0, observed)
    assert c["fp"] == c["fn"] == 0, (rho, saturated)
    assert c["tp"] >= 3 and c["tn"] >= 3
    err = np.max(np.abs(np.asarray(m.traces.y - m.traces.ref)), axis=(1, 2))
    assert np.all(err[rho < 1.0] < STABLE_HOLD_MAX_ERROR), err
