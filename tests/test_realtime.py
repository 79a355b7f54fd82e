"""jaxmpc.realtime: the deployable AOT step is the closed loop's position MPC.

Reference: `rollout` (position MPC, law (30), linear reference, d from the model's
prediction) on the same plant, unquantised, float64. The AOT step is driven in a Python
loop by the true plant, exactly as a 500 Hz driver would drive it."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmpc import cable_robot, control, realtime
from jaxmpc import rollout as ro
from jaxmpc.core import ckernel

STEPS = 150  # 0.3 s of the move: the reference, FK and the law all change


@pytest.fixture(scope="module")
def x64():
    with jax.enable_x64(True):
        yield


@pytest.mark.parametrize("impl", ["array", "unrolled", "native"])
def test_aot_step_drives_the_plant_like_rollout(x64, impl):
    cfg = ro.LoopConfig(plant="cable_robot", task="position", controller="mpc",
                        duration=STEPS * 2e-3, quantize=False, traces=True)
    sc = ro.default_scenario(cfg, Hp=14.0)
    traces = jax.jit(lambda s: ro.rollout(cfg, s))(sc).traces
    ref = ro.joint_reference(cfg, sc.model, sc.reference)
    p = sc.plant
    if impl == "native":  # the "unrolled" step as generated C++, called through ctypes
        if ckernel.compiler() is None:
            pytest.skip("no C++ compiler")
        step, state = realtime.native_position_step(p, 14.0, sc.reference.start)
    else:
        step, state = realtime.compiled_position_step(p, 14.0, sc.reference.start, impl=impl)
        assert isinstance(step, jax.stages.Compiled)
    plant = ro.plant_functions(cfg)
    plant_step = jax.jit(lambda s, u: plant.step(p, s, p.torque_constant * u, cfg.Ts))
    x = plant.initial_state(p, sc.reference)
    us = []
    for k in range(STEPS):
        theta = plant.joints(p, x)[0]
        r, dr = ref.pos[k + 1], ref.pos[k + 1] - ref.pos[k]
        u, state = step(state, jnp.concatenate([theta, r, dr]))
        us.append(np.asarray(u))
        x = plant_step(x, u)
    # 1e-8 A of ~1 A: the array vs scalar-kernel round-off (both run the same Newton
    # step from the same warm start), amplified by the law's 1/T_s^2 gains over 150 steps.
    np.testing.assert_allclose(np.array(us), np.asarray(traces.u), rtol=0, atol=1e-8)


def test_default_fk_iterations_is_the_measured_choice():
    assert ro.LoopConfig().fk_iterations == cable_robot.CLOSED_LOOP_FK_ITERATIONS == 1


def test_one_newton_step_from_the_advanced_pose_meets_the_count_budget(x64):
    """CLOSED_LOOP_FK_ITERATIONS' measurement: on the paper's move (quantised, 3 s), one
    Newton step from the advanced warm start leaves the joint residual under 1e-3 of an
    encoder count, and the loop's sse is that of 3 iterations to 1e-6 (measured 2e-7:
    the residual moves the model terms by about 1e-7 of themselves)."""
    cfg = ro.LoopConfig(plant="cable_robot", task="position", controller="mpc", duration=3.0)
    sc = ro.default_scenario(cfg)
    run = lambda c: jax.jit(lambda s: ro.rollout(c, s))(sc)  # noqa: E731
    one, three = run(cfg), run(cfg.replace(fk_iterations=3))
    count = 2 * np.pi / float(sc.plant.encoder_counts_per_rev)
    assert float(one.max_fk_residual) < 1e-3 * count
    assert float(three.max_fk_residual) < 1e-12
    np.testing.assert_allclose(float(one.sse), float(three.sse), rtol=1e-6)


def test_bad_impl_is_refused_by_name():
    with pytest.raises(ValueError, match="impl"):
        realtime.position_step_fn(cable_robot.default_params(), 14.0, impl="fast")


@pytest.mark.parametrize("clipped", [False, True])
def test_prediction_is_the_model_solve_whether_or_not_the_clip_acts(x64, clipped):
    """The step's prediction of the next theta (for the next d) takes the law's own
    acceleration unless the clip acted, and the 6x6 solve when it did; either way it
    must equal theta + theta_dot T_s + a T_s^2 / 2 with a = M^-1 (K_tau u - h_N) solved
    independently (numpy). 1e-12 rad: float64 round-off of a ~1e-6 rad correction."""
    p = cable_robot.default_params()
    state = realtime.initial_state(p, [0.0, 0.0, 0.4])
    hold = np.abs(np.asarray(state[13:19]))
    if clipped:  # a limit under every joint's holding current
        p = dataclasses.replace(p, current_limit=0.5 * float(hold.min()))
    theta = state[7:13] + 1e-7  # a small step off the hold: the law's correction is small
    inputs = jnp.concatenate([theta, state[7:13], jnp.zeros(6)])
    u, new = jax.jit(realtime.position_step_fn(p, 14.0))(state, inputs)
    limit = float(p.current_limit)
    assert np.all(np.abs(np.asarray(u)) == limit) if clipped else np.all(np.abs(u) < limit)
    Ts = 1.0 / p.servo_rate_hz
    theta_dot = (theta - state[7:13]) / Ts
    M, h, _, _ = cable_robot.model_from_joints(p, theta, theta_dot, (state[0:3], state[3:7]),
                                               Ts, reference=True)
    a = np.linalg.solve(np.asarray(M), p.torque_constant * np.asarray(u) - np.asarray(h))
    expected = np.asarray(theta + theta_dot * Ts) + 0.5 * a * Ts**2
    np.testing.assert_allclose(np.asarray(new[19:25]), expected, rtol=0, atol=1e-12)


@pytest.mark.parametrize("kwargs", [dict(task="velocity"), dict(reference="preview"),
                                    dict(Hc=2), dict(prediction="fast")])
def test_law_prediction_is_refused_by_name_outside_the_linear_position_law(kwargs):
    """The step's shortcut (the law's own acceleration for the prediction) exists only for
    law (30); any other law, or an unknown mode, is refused before tracing."""
    args = dict(task="position", reference="linear", Hc=None, prediction="law") | kwargs
    task = args.pop("task")
    with pytest.raises(ValueError, match="prediction"):
        control.mpc_controller(task, control.MPCParams(jnp.asarray(14.0)), jnp.ones(6),
                               1.0, 2e-3, **args)
