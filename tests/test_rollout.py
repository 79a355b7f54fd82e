"""Closed loop, controllers, PID and sensors."""

import dataclasses
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmpc import cable_robot, pid, sensors
from jaxmpc import rollout as ro

# Central differences of a smooth float64 loss with step 1e-6 relative: truncation
# O(h^2) ~ 1e-12 and cancellation ~ 1e-16 / 1e-6 = 1e-10 relative.
GRAD_RTOL = 1e-5


def test_quantize_is_on_grid_with_identity_gradient():
    counts = 8192.0
    angles = jnp.linspace(-3.0, 3.0, 101)
    q = sensors.quantize(angles, counts)
    steps = q / (2 * np.pi / counts)
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-9)
    assert np.max(np.abs(q - angles)) <= np.pi / counts + 1e-12
    grad = jax.grad(lambda a: jnp.sum(sensors.quantize(a, counts)))(angles)
    np.testing.assert_array_equal(grad, np.ones_like(angles))


def test_backward_difference_velocity():
    state = sensors.init(jnp.array([1.0]))
    _, vel, state = sensors.measure(state, jnp.array([1.004]), 2e-3)
    np.testing.assert_allclose(vel, [2.0])


def test_pid_clamp_stops_integrating_in_saturation():
    gains = pid.PIDGains(jnp.array([100.0]), jnp.array([50.0]), jnp.array([0.0]))
    state = pid.init(jnp.zeros(1), jnp.zeros(1), jnp.array([0.5]))
    u, new = pid.update(gains, state, jnp.array([1.0]), jnp.zeros(1), 2e-3, 5.0,
                        anti_windup="clamp")
    assert u[0] == 5.0 and new.integral[0] == 0.5
    u, new = pid.update(gains, state, jnp.array([1.0]), jnp.zeros(1), 2e-3, 5.0,
                        anti_windup="none")
    assert new.integral[0] == pytest.approx(0.5 + 50.0 * 2e-3)


def test_pd_holds_its_preload_and_filter_smooths():
    gains = pid.PIDGains(jnp.array([1.0]), jnp.array([0.0]), jnp.array([1.0]), jnp.array(0.01))
    state = pid.init(jnp.zeros(1), jnp.zeros(1), jnp.array([0.3]))
    u, new = pid.update(gains, state, jnp.zeros(1), jnp.array([0.002]), 2e-3, 10.0)
    # raw derivative on measurement = -1 rad/s, filtered by Ts / (tau_f + Ts) = 1/6.
    np.testing.assert_allclose(new.deriv, [-1.0 / 6.0])
    np.testing.assert_allclose(u, [0.3 - 1.0 / 6.0])


@pytest.mark.parametrize("field", ["kp", "ki", "kd"])
def test_negative_gain_is_rejected(field):
    gains = pid.PIDGains(1.0, 1.0, 1.0)._replace(**{field: -1.0})
    with pytest.raises(ValueError, match=field):
        pid.check_gains(gains)


@pytest.mark.parametrize("changes,field", [
    (dict(task="torque"), "task"), (dict(Ts=0.0), "Ts"), (dict(duration=-1.0), "duration"),
    (dict(Hc=0), "Hc"), (dict(controller="lqr"), "controller"), (dict(derivative="x"), "derivative"),
])
def test_bad_loop_config(changes, field):
    with pytest.raises(ValueError, match=field):
        ro.LoopConfig(**changes)


PEND = ro.LoopConfig(plant="pendulum", task="velocity", controller="mpc", duration=0.6,
                     quantize=False)


@pytest.fixture(scope="module")
def pend_run():
    return jax.jit(partial(ro.rollout, PEND))


def test_pendulum_mpc_tracks_velocity_steps(pend_run):
    m = pend_run(ro.default_scenario(PEND))
    assert not bool(m.diverged)
    # The first step asks 2 rad/s from rest; after the transient the error is small.
    assert float(m.rms_error[0]) < 0.5 and np.all(np.isfinite(m.rms_du))


def test_vmap_over_horizon_equals_individual(pend_run):
    hps = jnp.array([2.0, 4.0, 9.0])
    base = ro.default_scenario(PEND)
    batch = jax.vmap(lambda hp: base._replace(mpc=base.mpc._replace(Hp=hp)))(hps)
    batched = jax.jit(jax.vmap(partial(ro.rollout, PEND)))(batch)
    for i, hp in enumerate(hps):
        single = pend_run(base._replace(mpc=base.mpc._replace(Hp=hp)))
        np.testing.assert_allclose(batched.sse[i], single.sse, rtol=1e-12)


def _assert_nan_free(m):
    for leaf in jax.tree_util.tree_leaves(m._replace(traces=None)):
        assert np.all(~np.isnan(np.asarray(leaf, dtype=float)))


def test_error_past_bound_is_flagged(pend_run):
    # The first velocity step asks 2 rad/s from rest: a 1 rad/s bound trips at once.
    cfg = PEND.replace(error_bound=1.0)
    m = jax.jit(partial(ro.rollout, cfg))(ro.default_scenario(cfg))
    assert bool(m.diverged)
    assert not bool(pend_run(ro.default_scenario(PEND)).diverged)
    _assert_nan_free(m)


def test_non_finite_state_is_flagged_nan_free(pend_run):
    # A zero smoothing scale makes the plant's friction 0/0 = NaN at rest.
    sc = ro.default_scenario(PEND)
    broken = dataclasses.replace(sc.plant, coulomb_velocity_scale=jnp.asarray(0.0))
    m = pend_run(sc._replace(plant=broken))
    assert bool(m.diverged)
    _assert_nan_free(m)


def test_rollout_gradients_match_finite_differences():
    cfg = PEND.replace(duration=0.2)
    base = ro.default_scenario(cfg)

    def loss_hp(hp):
        return ro.rollout(cfg, base._replace(mpc=base.mpc._replace(Hp=hp))).sse

    hp = jnp.asarray(4.3)
    g = jax.grad(loss_hp)(hp)
    h = 1e-6 * hp
    fd = (loss_hp(hp + h) - loss_hp(hp - h)) / (2 * h)
    np.testing.assert_allclose(g, fd, rtol=GRAD_RTOL)

    pcfg = cfg.replace(controller="pid")

    def loss_gains(log_kp):
        g0 = base.pid
        return ro.rollout(pcfg, base._replace(pid=g0._replace(kp=jnp.exp(log_kp)))).sse

    x = jnp.log(base.pid.kp)
    g = jax.grad(loss_gains)(x)
    e = jnp.array([1e-6])
    fd = (loss_gains(x + e) - loss_gains(x - e)) / 2e-6
    np.testing.assert_allclose(g, fd, rtol=GRAD_RTOL)


def test_robot_holds_still_under_mpc_and_pid():
    traj = cable_robot.default_trajectory()
    hold = dataclasses.replace(traj, end=traj.start)
    for controller in ("mpc", "pid"):
        cfg = ro.LoopConfig(plant="cable_robot", task="position", controller=controller,
                            duration=0.06, quantize=False)
        sc = ro.default_scenario(cfg)._replace(reference=hold)
        m = jax.jit(partial(ro.rollout, cfg))(sc)
        # Perfect model, exact sensors, held by its true holding current from t = 0:
        # any error is the integrator's and FK's rounding.
        assert float(jnp.max(m.max_error)) < 1e-7, controller
        assert float(m.min_tension) > 0
