"""The MJX backend against MuJoCo C and against the hand-written JAX plants.

Runs in float64 (conftest enables x64). MJX compiles slowly on the CPU, so
each plant's 1 s rollout is compiled once (module fixtures) and the tests read
the results of a few named cases. The plant parameters are traced arguments
of that program, mapped onto mjx.Model fields by `*_with_params` inside the
step, so one compiled rollout serves every case. The pendulum's rollout is
also vmapped over a batch of parameter sets (friction, payload mass): the
"batch of models" check. (The robot's cases run through an unbatched program:
vmapping MJX's robot graph triples its tracing time on the CPU, and the
pendulum already exercises the same with_params-under-vmap path.)
"""

from __future__ import annotations

import functools
import os

import mujoco
import numpy as np
import pytest

import jax
import jax.numpy as jnp

from jaxmpc import cable_robot, pendulum
from jaxmpc.core import pytree as params
from jaxmpc.plants import mjx as mp

DT = 2e-3  # control period [s] (500 Hz)
N_STEPS = 500  # 1 s open loop

# ---- tolerances (max abs error over the 500 control steps) ----
# MJX (rk4_step on mjx.forward) vs MuJoCo C (mj_step, RK4), no constraint rows:
# the same RK4-Munthe-Kaas arithmetic on forward dynamics that agree to
# ~1e-15 relative; 1000 steps accumulate rounding to ~1e-15 (measured 1.1e-15
# in qpos, 4.6e-15 in qvel). 1e-11 leaves a wide margin for other BLAS/CPUs.
MJX_VS_C_TOL = 1e-11
# Pendulum with Coulomb friction: the frictionloss row is solved iteratively
# (Newton, opt.tolerance = 1e-8) by two different solver implementations, so
# they agree to the solver tolerance, not to rounding (measured 3.4e-9 rad,
# 1.4e-8 rad/s).
MJX_VS_C_FRICTION_Q_TOL = 1e-7  # [rad]
MJX_VS_C_FRICTION_QD_TOL = 1e-6  # [rad/s]
# Hand-written robot vs MJX: the same rigid-cable dynamics (Cartesian
# Newton-Euler with reflected pulley inertia vs MuJoCo's tendon armature, equal
# to rounding) and two variants of the same integrator: RK4-Munthe-Kaas with a
# 3rd-order dexp^-1, in world axes (hand-written, q = exp(phi) q0) and in body
# axes (MuJoCo, q = q0 exp(phi)). Both are 4th order; they differ by their
# truncation errors. Measured at the default h = 1 ms (2 substeps): position
# 3e-14 m, quaternion 9e-13, omega 1e-11 rad/s, theta 1.1e-11 rad, theta_dot
# 9e-11 rad/s (16x less at h = 0.5 ms, as 4th order predicts).
ROBOT_POSE_TOL = 1e-10  # [m] and quaternion components
ROBOT_THETA_TOL = 1e-9  # [rad]; theta = rho / r is 50x the pose scale (r = 2 cm)
ROBOT_THETA_DOT_TOL = 1e-8  # [rad/s]
# Hand-written pendulum vs MJX with F_c = 0: the same ODE and RK4. MJX keeps
# its friction row at the 1e-12 N m floor (MIN_FRICTIONLOSS), worth at most
# F / I t^2 / 2 = 8e-11 rad over 1 s; measured 5e-15 rad, 2e-14 rad/s.
PEND_Q_TOL = 1e-9  # [rad]
PEND_QD_TOL = 1e-9  # [rad/s]
# With F_c = 4e-3 N m the two frictions differ by design: MuJoCo's
# frictionloss is dry friction (sticks at rest, a soft constraint), the
# hand-written one is F_c tanh(qd / 0.01 rad/s). They disagree near each
# velocity reversal. Measured 2.6e-3 rad and 2.0e-2 rad/s while the pendulum
# swings over +-1.2 rad at up to ~8 rad/s; the bound is ~4x that.
FRICTION_Q_TOL = 1e-2  # [rad]
FRICTION_QD_TOL = 1e-1  # [rad/s]
# Static equilibrium: the hand-written model's holding torque is exact for
# the MJX robot too, so it stays put up to rounding (measured 1.6e-16 m).
EQUILIBRIUM_DRIFT_TOL = 1e-10  # [m], [m/s]


def _time():
    return np.arange(N_STEPS) * DT


def _rollout(step, joints, dt):
    """(params, state0, torques (N, n)) -> (states (N, ...), (theta, theta_dot)) after each step."""

    def roll(p, s0, torques):
        def f(s, u):
            s = step(p, s, u, dt)
            return s, (s, joints(p, s))

        return jax.lax.scan(f, s0, torques)[1]

    return roll


def _stack(trees):
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *trees)


def _c_rollout(mjm, qpos, qvel, torques):
    """MuJoCo C: qpos, qvel after each control step of DT (N, nq), (N, nv)."""
    substeps = mp.substep_count(DT, mjm.opt.timestep)
    d = mujoco.MjData(mjm)
    d.qpos[:] = qpos
    d.qvel[:] = qvel
    out_q, out_v = [], []
    for u in np.asarray(torques):
        d.ctrl[:] = u
        for _ in range(substeps):
            mujoco.mj_step(mjm, d)
        out_q.append(d.qpos.copy())
        out_v.append(d.qvel.copy())
    return np.array(out_q), np.array(out_v)


def _max(a, b):
    return float(np.max(np.abs(np.asarray(a) - np.asarray(b))))


# ------------------------------------------------------------------ pendulum

PEND_Q0 = 0.3  # [rad]


@pytest.fixture(scope="module")
def pend():
    p = pendulum.default_params()
    cases = {
        "friction": p,
        "frictionless": params.replace(p, coulomb_friction=jnp.asarray(0.0)),
        # a heavier link (payload at the tip): mass, CoM and pivot inertia all change
        "heavy": params.replace(p, mass=jnp.asarray(0.15), com_distance=jnp.asarray(0.25),
                                inertia_pivot=jnp.asarray(p.inertia_pivot + 0.05 * 0.3**2)),
    }
    mjm, _ = mp.pendulum_model(p, DT)  # the C model: same MJCF and timestep as the MJX plant's
    plant = mp.pendulum_plant()  # the contract path (mp.pendulum_step), as jaxmpc.rollout uses it
    t = _time()
    torque = jnp.asarray((0.05 + 0.15 * np.sin(2 * np.pi * 1.3 * t))[:, None])  # [N m]
    batch = _stack(list(cases.values()))
    mjx_roll = jax.jit(jax.vmap(_rollout(plant.step, plant.joints, DT), in_axes=(0, None, None)))
    states, (q, qd) = mjx_roll(batch, mp.pendulum_initial_state(p, PEND_Q0), torque)
    jax_roll = jax.jit(jax.vmap(_rollout(pendulum.step, pendulum.joints, DT),
                                in_axes=(0, None, None)))
    _, (qh, qdh) = jax_roll(batch, pendulum.initial_state(p, PEND_Q0), torque)
    names = list(cases)
    q, qd, qh, qdh = (np.asarray(x) for x in (q, qd, qh, qdh))
    return dict(
        p=cases, mjm=mjm, torque=torque, states=states,
        mjx={n: (q[i], qd[i]) for i, n in enumerate(names)},
        jax={n: (qh[i], qdh[i]) for i, n in enumerate(names)},
    )


def test_pendulum_mjx_matches_mujoco_c_with_friction(pend):
    q, qd = pend["mjx"]["friction"]
    cq, cv = _c_rollout(pend["mjm"], [PEND_Q0], [0.0], pend["torque"])
    assert _max(q, cq) < MJX_VS_C_FRICTION_Q_TOL
    assert _max(qd, cv) < MJX_VS_C_FRICTION_QD_TOL


def test_pendulum_mjx_matches_mujoco_c_frictionless(pend):
    p = pend["p"]["frictionless"]
    mjm = mujoco.MjModel.from_xml_string(mp.pendulum_mjcf(p, DT))  # C: no friction row at all
    q, qd = pend["mjx"]["frictionless"]
    cq, cv = _c_rollout(mjm, [PEND_Q0], [0.0], pend["torque"])
    assert _max(q, cq) < PEND_Q_TOL
    assert _max(qd, cv) < PEND_QD_TOL


def test_pendulum_hand_written_matches_mjx_frictionless(pend):
    q, qd = pend["mjx"]["frictionless"]
    qh, qdh = pend["jax"]["frictionless"]
    assert float(np.ptp(q)) > 1.0  # it really swings
    assert _max(q, qh) < PEND_Q_TOL
    assert _max(qd, qdh) < PEND_QD_TOL


def test_pendulum_hand_written_vs_mjx_coulomb_friction(pend):
    """Dry (MuJoCo) vs tanh-smoothed (hand-written) friction: close, not equal."""
    q, qd = pend["mjx"]["friction"]
    qh, qdh = pend["jax"]["friction"]
    assert _max(q, qh) < FRICTION_Q_TOL
    assert _max(qd, qdh) < FRICTION_QD_TOL
    # ... and the friction is really there: both differ from the frictionless run by more.
    q0, _ = pend["mjx"]["frictionless"]
    assert _max(q, q0) > 3 * _max(q, qh)


def test_vmap_over_pendulum_models(pend):
    """Each member of the vmapped batch ran its own model: the heavy link
    matches MuJoCo C compiled from its own parameters, and differs from the
    default link by far more than that agreement."""
    p = pend["p"]["heavy"]
    mjm = mujoco.MjModel.from_xml_string(mp.pendulum_mjcf(p, DT))
    q, qd = pend["mjx"]["heavy"]
    cq, cv = _c_rollout(mjm, [PEND_Q0], [0.0], pend["torque"])
    assert _max(q, cq) < MJX_VS_C_FRICTION_Q_TOL
    assert _max(qd, cv) < MJX_VS_C_FRICTION_QD_TOL
    assert _max(q, pend["mjx"]["friction"][0]) > 0.1
    qh, qdh = pend["jax"]["heavy"]
    assert _max(q, qh) < FRICTION_Q_TOL


# --------------------------------------------------------------- cable robot

START = np.array([0.0, 0.0, 0.4])  # trajectory start [m]
IDENT = np.array([1.0, 0.0, 0.0, 0.0])


@pytest.fixture(scope="module")
def robot():
    p = cable_robot.default_params()
    payload = params.replace(p, mass=jnp.asarray(0.8), inertia_diag=1.3 * p.inertia_diag)
    light = params.replace(p, mass=jnp.asarray(0.5))
    hold = np.asarray(cable_robot.bias(p, jnp.asarray(START), jnp.asarray(IDENT), jnp.zeros(6)))
    t = _time()
    freqs = np.array([1.0, 1.5, 2.0, 2.5, 3.0, 3.5])  # [Hz]
    wiggle = 2e-3 * np.sin(2 * np.pi * freqs * t[:, None] + np.arange(6))  # [N m], ~10 % of hold
    payload_hold = np.asarray(
        cable_robot.bias(payload, jnp.asarray(START), jnp.asarray(IDENT), jnp.zeros(6)))
    # name: (params, torques (N, 6))
    cases = {
        "wiggle": (p, hold + wiggle),
        "hold": (p, np.tile(hold, (N_STEPS, 1))),
        "payload": (payload, payload_hold + wiggle),
        "light": (light, np.tile(hold, (N_STEPS, 1))),  # 0.5 kg on 0.6 kg holding torques: rises
    }
    mjm, _ = mp.cable_robot_model(p, DT, position=START)  # the C model
    plant = mp.cable_robot_plant()  # the contract path (mp.cable_robot_step)
    s0 = mp.cable_robot_initial_state(p, START, IDENT)
    h0 = cable_robot.initial_state(p, START, IDENT)
    # joints plus the pose in the hand-written plant's conventions, inside the jitted program
    mjx_roll = jax.jit(_rollout(
        plant.step, lambda pc, s: (plant.joints(pc, s), mp.cable_robot_pose(s)), DT))
    jax_roll = jax.jit(_rollout(cable_robot.step, cable_robot.joints, DT))
    out = {}
    for name, (pc, torques) in cases.items():
        states, (joints, pose) = mjx_roll(pc, s0, jnp.asarray(torques))
        hstates, hjoints = jax_roll(pc, h0, jnp.asarray(torques))
        traces = jax.tree_util.tree_map(np.asarray, dict(
            mjx=states, joints=joints, pose=pose, jax=hstates, jax_joints=hjoints))
        out[name] = dict(p=pc, torques=torques, **traces)
    return dict(mjm=mjm, s0=s0, cases=out)


def _c_model_for(mjm, p):
    """A copy of the C model with the payload fields of `p` (what with_params changes)."""
    m = mujoco.MjModel.from_xml_string(mp.cable_robot_mjcf(p, DT, position=START))
    assert m.opt.timestep == mjm.opt.timestep
    return m


@pytest.mark.parametrize("case", ["wiggle", "payload", "light"])
def test_robot_mjx_matches_mujoco_c(robot, case):
    c = robot["cases"][case]
    mjm = robot["mjm"] if case == "wiggle" else _c_model_for(robot["mjm"], c["p"])
    cq, cv = _c_rollout(mjm, robot["s0"].qpos, robot["s0"].qvel, c["torques"])
    assert _max(c["mjx"].qpos, cq) < MJX_VS_C_TOL
    assert _max(c["mjx"].qvel, cv) < MJX_VS_C_TOL


@pytest.mark.parametrize("case", ["wiggle", "payload", "light"])
def test_robot_hand_written_matches_mjx(robot, case):
    c = robot["cases"][case]
    pose, h = c["pose"], c["jax"]
    assert _max(pose.position, h.position) < ROBOT_POSE_TOL
    assert _max(pose.quat, h.quat) < ROBOT_POSE_TOL
    assert _max(pose.velocity, h.velocity) < ROBOT_POSE_TOL
    assert _max(pose.angular_velocity, h.angular_velocity) < ROBOT_POSE_TOL
    assert _max(c["joints"][0], c["jax_joints"][0]) < ROBOT_THETA_TOL
    assert _max(c["joints"][1], c["jax_joints"][1]) < ROBOT_THETA_DOT_TOL


def test_robot_wiggle_really_moves(robot):
    """The open-loop comparison is not vacuous: the platform translates by
    millimetres and tilts by degrees (quaternion vector part ~0.07)."""
    pose = robot["cases"]["wiggle"]["pose"]
    assert float(np.max(np.ptp(pose.position, axis=0))) > 5e-3
    assert float(np.max(np.abs(pose.quat[:, 1:]))) > 0.03


def test_robot_holding_torque_is_an_equilibrium_of_mjx(robot):
    c = robot["cases"]["hold"]
    pose = c["pose"]
    assert _max(pose.position, START[None]) < EQUILIBRIUM_DRIFT_TOL
    assert _max(pose.quat, IDENT[None]) < EQUILIBRIUM_DRIFT_TOL
    assert float(np.max(np.abs(c["mjx"].qvel))) < EQUILIBRIUM_DRIFT_TOL
    # theta stays at the IK of the start pose
    theta0 = cable_robot.inverse_kinematics(c["p"], jnp.asarray(START), jnp.asarray(IDENT))
    assert _max(c["joints"][0], theta0[None]) < EQUILIBRIUM_DRIFT_TOL / c["p"].pulley_radius


def test_payload_mass_is_a_traced_parameter(robot):
    """One compiled rollout, different payloads: the 0.5 kg platform on the
    0.6 kg holding torques rises, the 0.6 kg one stays (each matched C above)."""
    z_hold = robot["cases"]["hold"]["mjx"].qpos[-1, 2]
    z_light = robot["cases"]["light"]["mjx"].qpos[-1, 2]
    assert float(z_hold) == pytest.approx(START[2], abs=1e-12)
    # A quarter of the free-flight rise (0.1/0.5) g t^2 / 2 at least (the
    # cables' geometry and the reflected pulley inertia slow it).
    assert float(z_light - START[2]) > 0.25 * 0.5 * (0.1 / 0.5) * 9.81


# ------------------------------------------------- cheap checks (no MJX jit)


def test_with_params_reproduces_compiled_models():
    """with_params(model, p') writes exactly the fields a model compiled from p' has."""
    rp = cable_robot.default_params()
    rp2 = params.replace(rp, mass=jnp.asarray(0.9), inertia_diag=jnp.asarray([2e-3, 2.5e-3, 3e-3]),
                         pulley_radius=jnp.asarray(0.025), pulley_inertia=jnp.asarray(6e-5),
                         viscous_friction=jnp.asarray(8e-5), gravity=jnp.asarray(9.7),
                         a_local=1.1 * rp.a_local)
    _, base = mp.cable_robot_model(rp, DT)
    mjm2 = mujoco.MjModel.from_xml_string(mp.cable_robot_mjcf(rp2, DT))
    got = mp.cable_robot_with_params(base, rp2)
    for f in ["body_mass", "body_subtreemass", "body_inertia", "site_pos", "tendon_armature",
              "tendon_damping", "actuator_gear"]:
        np.testing.assert_allclose(np.asarray(getattr(got, f)), getattr(mjm2, f), rtol=1e-14,
                                   atol=1e-15, err_msg=f)
    np.testing.assert_allclose(np.asarray(got.opt.gravity), mjm2.opt.gravity)

    pp = pendulum.default_params()
    pp2 = params.replace(pp, mass=jnp.asarray(0.2), com_distance=jnp.asarray(0.15),
                         inertia_pivot=jnp.asarray(7e-3), rotor_inertia=jnp.asarray(3e-5),
                         viscous_friction=jnp.asarray(2e-4), coulomb_friction=jnp.asarray(1e-2))
    _, base = mp.pendulum_model(pp, DT)
    mjm2 = mujoco.MjModel.from_xml_string(mp.pendulum_mjcf(pp2, DT))
    got = mp.pendulum_with_params(base, pp2)
    for f in ["body_mass", "body_subtreemass", "body_ipos", "body_inertia", "dof_armature",
              "dof_damping", "dof_frictionloss", "dof_invweight0"]:
        np.testing.assert_allclose(np.asarray(getattr(got, f)), getattr(mjm2, f), rtol=1e-12,
                                   atol=1e-15, err_msg=f)


def test_robot_joints_are_tendon_lengths_over_r():
    """joints() = (ten_length / r, ten_velocity / r) of MuJoCo's spatial tendons."""
    p = cable_robot.default_params()
    mjm, _ = mp.cable_robot_model(p, DT)
    s = mp.cable_robot_initial_state(p, [0.05, -0.03, 0.6], [0.99, 0.05, -0.08, 0.1],
                                     velocity=[0.1, 0.2, -0.3], angular_velocity=[0.5, -0.4, 0.3])
    d = mujoco.MjData(mjm)
    d.qpos[:] = np.asarray(s.qpos)
    d.qvel[:] = np.asarray(s.qvel)
    mujoco.mj_forward(mjm, d)
    theta, theta_dot = mp.cable_robot_joints(p, s)
    r = float(p.pulley_radius)
    np.testing.assert_allclose(np.asarray(theta), d.ten_length / r, rtol=1e-13)
    np.testing.assert_allclose(np.asarray(theta_dot), d.ten_velocity / r, rtol=1e-11, atol=1e-12)
    # and the pose round-trips through the MuJoCo state (world <-> body angular velocity)
    pose = mp.cable_robot_pose(s)
    np.testing.assert_allclose(np.asarray(pose.angular_velocity), [0.5, -0.4, 0.3], atol=1e-15)


def test_positive_torque_pays_cable_out():
    """Sign convention: from the holding state, a torque less negative than the
    holding torque on cable 0 lets it pay out (length and theta grow)."""
    p = cable_robot.default_params()
    mjm, _ = mp.cable_robot_model(p, DT, position=START)
    hold = np.asarray(cable_robot.bias(p, jnp.asarray(START), jnp.asarray(IDENT), jnp.zeros(6)))
    assert np.all(hold < 0)  # winding torque holds the load
    extra = np.zeros(6)
    extra[0] = 0.1 * abs(hold[0])
    d = mujoco.MjData(mjm)
    mujoco.mj_forward(mjm, d)
    rho0 = d.ten_length.copy()
    d.ctrl[:] = hold + extra
    for _ in range(100):
        mujoco.mj_step(mjm, d)
    mujoco.mj_forward(mjm, d)
    assert d.ten_length[0] - rho0[0] > 1e-5
    # the tendon force is the actuator's: gear 1/r times the torque
    np.testing.assert_allclose(d.actuator_force, hold + extra, rtol=1e-12)
    np.testing.assert_allclose(mjm.actuator_gear[:, 0], 1 / float(p.pulley_radius), rtol=1e-15)


def test_explicit_model_step_rejects_dt_that_is_not_a_multiple_of_its_timestep():
    p = pendulum.default_params()
    _, model = mp.pendulum_model(p, DT)  # timestep 1 ms
    plant = mp.pendulum_plant(model=model)
    with pytest.raises(ValueError, match="multiple"):
        plant.step(p, mp.pendulum_initial_state(p), jnp.zeros(1), 1.5e-3)


def test_export_mjcf(tmp_path):
    paths = mp.export_mjcf(tmp_path)
    assert [x.name for x in paths] == ["pendulum.xml", "cable_robot.xml"]
    pend_m = mujoco.MjModel.from_xml_path(str(paths[0]))
    rob_m = mujoco.MjModel.from_xml_path(str(paths[1]))
    pp, rp = pendulum.default_params(), cable_robot.default_params()
    # current-driven actuators (the gear K_m / r), limited to +-current_limit
    np.testing.assert_allclose(pend_m.actuator_gear[0, 0], float(pp.torque_constant))
    np.testing.assert_allclose(rob_m.actuator_gear[:, 0],
                               float(rp.torque_constant) / float(rp.pulley_radius))
    np.testing.assert_allclose(rob_m.actuator_ctrlrange[:, 1], float(rp.current_limit))
    assert rob_m.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    assert rob_m.opt.timestep == pytest.approx(DT / rp.substeps)
    # the "hold" keyframe is a static equilibrium of the exported model
    d = mujoco.MjData(rob_m)
    mujoco.mj_resetDataKeyframe(rob_m, d, 0)
    q0 = d.qpos.copy()
    assert np.all(d.ctrl < 0)
    for _ in range(N_STEPS):
        mujoco.mj_step(rob_m, d)
    assert _max(d.qpos, q0) < 1e-9


# --------------------------------------- closed loop through jaxmpc.rollout

# Compiling the closed loop on MJX costs ~10 s (pendulum) and ~20 s (robot) of
# CPU on top of the hand-written loops, which does not fit the suite's budget:
# opt in with JAXMPC_SLOW=1.
slow = pytest.mark.skipif(not os.environ.get("JAXMPC_SLOW"),
                          reason="closed loop on MJX: ~45 s of CPU compile; set JAXMPC_SLOW=1")
# Robot, position MPC (H_p = 14), quantised encoders, 1.2 s: the plants agree
# to ~1e-13 rad, so every encoder reading and every current is the same
# (measured: max |d theta| 1e-13 rad, max |d u| = 0 A).
CLOSED_LOOP_THETA_TOL = 1e-9  # [rad]
# Pendulum, velocity MPC (H_p = 4): without Coulomb friction the same
# (measured 6e-15 rad/s, equal currents); with it, dry vs tanh friction flips
# a few encoder quanta (0.048 rad/s) near velocity reversals, which the velocity
# law turns into current differences (measured max 1.2 A, 0.034 rad/s), while
# the RMS tracking error agrees to 3e-5 relative.
CLOSED_LOOP_QD_TOL = 1e-9  # [rad/s], frictionless
CLOSED_LOOP_RMS_RTOL = 1e-3  # with friction


@functools.lru_cache(maxsize=None)
def _jitted_rollout(cfg):
    from jaxmpc import rollout as R

    return jax.jit(functools.partial(R.rollout, cfg))


def _closed_loops(kind, task, duration, **scenario):
    from jaxmpc import rollout as R

    out = {}
    for backend in ("jax", "mjx"):
        cfg = R.LoopConfig(plant=kind, task=task, backend=backend, duration=duration, traces=True)
        metrics = _jitted_rollout(cfg)(R.default_scenario(cfg, **scenario))
        out[backend] = jax.tree_util.tree_map(np.asarray, metrics)
    return out["jax"], out["mjx"]


@slow
def test_closed_loop_robot_position_mpc_hand_written_vs_mjx():
    a, b = _closed_loops("cable_robot", "position", 1.2)
    assert not a.diverged and not b.diverged
    assert _max(a.traces.y, b.traces.y) < CLOSED_LOOP_THETA_TOL
    np.testing.assert_allclose(b.rms_error, a.rms_error, rtol=1e-6)
    np.testing.assert_allclose(b.min_tension, a.min_tension, rtol=1e-6)


@slow
def test_closed_loop_pendulum_velocity_mpc_hand_written_vs_mjx():
    p = pendulum.default_params()
    a, b = _closed_loops("pendulum", "velocity", 1.0,
                         plant=params.replace(p, coulomb_friction=jnp.asarray(0.0)))
    assert _max(a.traces.y, b.traces.y) < CLOSED_LOOP_QD_TOL
    a, b = _closed_loops("pendulum", "velocity", 1.0)
    assert not a.diverged and not b.diverged
    np.testing.assert_allclose(b.rms_error, a.rms_error, rtol=CLOSED_LOOP_RMS_RTOL)
