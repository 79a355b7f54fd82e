"""Every Metrics field recomputed in NumPy from the run's own traces (float64).

`jaxmpc.rollout.rollout` computes its metrics online (running sums in the
scan carry). Here each field is recomputed from `Traces` (t, y, ref, q_meas,
u, tension) with the definitions written out in plain NumPy:

  * errors e_k = y(t_k) - ref(t_k) over the steps before a divergence (a run
    diverges at the first step whose |e| reaches `cfg.bound`; that step and
    every later one are excluded);
  * rms_error = sqrt(sum e^2 / count), max_error = max |e|, sse = sum e^2;
  * the move ends at t_end (robot: the trajectory's duration; pendulum: the
    start of its last velocity step), at sample k_end = round(t_end / Ts);
    final = ref[k_end]; the move's direction is sign(final - ref[0])
    (position) or sign(ref[k_end] - ref[k_end - 1]) (velocity: the last step);
  * overshoot = max over t_k >= t_end of max((y - final) * direction, 0);
  * settling_time = (last t_k >= t_end with any |e| > band) + Ts - t_end
    (0 if none; duration - t_end when diverged);
  * rms_current = sqrt(mean u^2); rms_du = sqrt(mean du^2), du_0 = u_0 - the
    true plant's holding current;
  * min_tension = min over steps and cables (+inf for the pendulum);
  * max_fk_residual = max of the IKP residual of the FK estimate, with the
    FK chain warm-started step after step from the trajectory's start pose.

Short runs with short moves (0.1-0.3 s), so the overshoot and settling
windows are exercised, for: pendulum velocity MPC and PID, robot velocity MPC,
robot position MPC and PID, and a pendulum run that diverges mid-run.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fastjit import compiled
from jaxmpc import cable_robot, pid
from jaxmpc import rollout as ro

# The online sums and the NumPy sums add the same float64 numbers in the same
# order, except sqrt/mean regrouping: agreement to a few ulps of the sums.
RTOL_SUM = 1e-12
# Exact reductions (max, min, the settling instant, counts): equal up to the
# float64 representation of k * Ts.
ATOL_EXACT = 1e-12


# Explicit PID gains (kp, ki, kd) per (plant, task), so the pinned golden
# numbers below do not move when the shipped or starting gains are retuned.
GAINS = {("pendulum", "velocity"): (4.0, 60.0, 0.0),
         ("cable_robot", "velocity"): (0.4, 10.0, 0.0),
         ("cable_robot", "position"): (20.0, 200.0, 0.5)}


def _gains(cfg):
    kp, ki, kd = GAINS[(cfg.plant, cfg.task)]
    full = lambda v: jnp.full(cfg.n_joints, v, jnp.float64)  # noqa: E731
    return pid.PIDGains(full(kp), full(ki), full(kd), full(0.0), full(0.0))


def _short_pendulum(cfg, steps=(2.0, 5.0, 3.0), step_duration=0.1, Hp=None):
    sc = ro.default_scenario(cfg, Hp=Hp, gains=_gains(cfg))
    exp = dataclasses.replace(sc.reference, velocity_steps=jnp.asarray(steps, jnp.float64),
                              step_duration=jnp.asarray(step_duration, jnp.float64))
    return sc._replace(reference=exp)


def _short_robot(cfg, rise=0.01, move=0.2, Hp=None):
    sc = ro.default_scenario(cfg, Hp=Hp, gains=_gains(cfg))
    traj = sc.reference
    traj = dataclasses.replace(traj, end=traj.start + jnp.asarray([0.0, 0.0, rise]),
                               duration=jnp.asarray(move, jnp.float64))
    return sc._replace(reference=traj)


CASES = {
    # name: (LoopConfig, scenario builder)
    "pendulum_velocity_mpc": (
        ro.LoopConfig(plant="pendulum", task="velocity", controller="mpc", duration=0.35),
        _short_pendulum),
    "pendulum_velocity_pid": (
        ro.LoopConfig(plant="pendulum", task="velocity", controller="pid", duration=0.35),
        _short_pendulum),
    # steps 2 -> 5 rad/s against a 2.5 rad/s bound: diverges at t = 0.1 s
    "pendulum_velocity_diverged": (
        ro.LoopConfig(plant="pendulum", task="velocity", controller="mpc", duration=0.35,
                      error_bound=2.5),
        _short_pendulum),
    "robot_velocity_mpc": (
        ro.LoopConfig(plant="cable_robot", task="velocity", controller="mpc", duration=0.3,
                      settle_band=0.05),
        _short_robot),
    "robot_position_mpc": (
        ro.LoopConfig(plant="cable_robot", task="position", controller="mpc", duration=0.3,
                      settle_band=2e-4),
        _short_robot),
    "robot_position_pid": (
        ro.LoopConfig(plant="cable_robot", task="position", controller="pid", duration=0.3,
                      settle_band=2e-4),
        _short_robot),
}


@functools.lru_cache(maxsize=None)
def _run(name):
    cfg, build = CASES[name]
    cfg = cfg.replace(traces=True)
    sc = build(cfg)
    m = compiled(partial(ro.rollout, cfg), sc)(sc)
    return cfg, sc, jax.tree_util.tree_map(np.asarray, m)


def _fk_residuals(cfg, sc, q_meas):
    """The FK chain of the loop, replayed on the measured angles (one scan): each
    period's warm start is the last estimate moved on by J qd_meas over Ts, qd_meas the
    encoder's backward difference (0 in the first period, at rest)."""

    def chain(model, start, qs):
        def f(pose, q_pair):
            q, q_last = q_pair
            position, quat, res = cable_robot.forward_kinematics(
                model, q, pose[0], pose[1], iterations=cfg.fk_iterations)
            # the twist from the array Jacobian, not from the kernel `terms` the loop uses
            twist = cable_robot.jacobian(model, position, quat) @ ((q - q_last) / cfg.Ts)
            return cable_robot.advance_pose(position, quat, twist, cfg.Ts), res

        pairs = (qs, jnp.concatenate([qs[:1], qs[:-1]]))
        return jax.lax.scan(f, (start, jnp.array([1.0, 0.0, 0.0, 0.0])), pairs)[1]

    return np.asarray(jax.jit(chain)(sc.model, sc.reference.start, jnp.asarray(q_meas)))


def expected_metrics(cfg, sc, tr) -> dict:
    """The Metrics of a run, recomputed from its traces in NumPy."""
    t, y, ref, u, tension = (np.asarray(x, np.float64) for x in
                             (tr.t, tr.y, tr.ref, tr.u, tr.tension))
    T = t.shape[0]
    Ts = cfg.Ts
    err = y - ref
    bad = ~np.all(np.isfinite(err), axis=1) | np.any(np.abs(err) >= cfg.bound, axis=1)
    first_bad = int(np.argmax(bad)) if bad.any() else T
    alive = np.arange(T) < first_bad
    count = max(int(alive.sum()), 1)
    e = np.where(alive[:, None], err, 0.0)
    if cfg.plant == "pendulum":
        t_end = (sc.reference.velocity_steps.shape[0] - 1) * float(sc.reference.step_duration)
    else:
        t_end = float(sc.reference.duration)
    k_end = int(np.clip(round(t_end / Ts), 1, T - 1))
    final = ref[k_end]
    if cfg.task == "velocity":
        direction = np.sign(ref[k_end] - ref[k_end - 1])
    else:
        direction = np.sign(final - ref[0])
    after = alive & (t >= t_end - 1e-9)
    beyond = np.maximum((y - final) * direction, 0.0)
    overshoot = np.max(np.where(after[:, None], beyond, 0.0), axis=0)
    outside = after & np.any(np.abs(e) > cfg.band, axis=1)
    last_outside = t[outside][-1] + Ts if outside.any() else t_end
    diverged = first_bad < T
    settling = cfg.duration - t_end if diverged else max(last_outside - t_end, 0.0)
    u_hold = np.asarray(ro.holding_current(cfg, sc.plant, sc.reference), np.float64)
    u_hold = u_hold * np.ones(cfg.n_joints)
    du = np.diff(np.concatenate([u_hold[None], u]), axis=0)
    ua, dua = np.where(alive[:, None], u, 0.0), np.where(alive[:, None], du, 0.0)
    if cfg.plant == "pendulum":
        min_tension = np.inf
    else:
        min_tension = float(np.min(tension[alive]))
    if cfg.plant == "cable_robot" and cfg.controller == "mpc":
        max_fk = float(np.max(_fk_residuals(cfg, sc, np.asarray(tr.q_meas))[alive]))
    else:
        max_fk = 0.0
    return dict(
        rms_error=np.sqrt(np.sum(e**2, axis=0) / count), max_error=np.max(np.abs(e), axis=0),
        sse=np.sum(e**2), overshoot=overshoot, settling_time=settling,
        rms_current=np.sqrt(np.sum(ua**2, axis=0) / count),
        rms_du=np.sqrt(np.sum(dua**2, axis=0) / count), min_tension=min_tension,
        max_fk_residual=max_fk, diverged=diverged, count=int(alive.sum()), t_end=t_end)


@pytest.mark.parametrize("name", list(CASES))
def test_metrics_equal_numpy_recomputation_from_traces(name):
    cfg, sc, m = _run(name)
    exp = expected_metrics(cfg, sc, m.traces)
    assert bool(m.diverged) == exp["diverged"] == (name == "pendulum_velocity_diverged")
    for field in ("rms_error", "sse", "rms_current", "rms_du"):
        np.testing.assert_allclose(getattr(m, field), exp[field], rtol=RTOL_SUM, atol=0,
                                   err_msg=field)
    for field in ("max_error", "overshoot", "settling_time", "max_fk_residual"):
        np.testing.assert_allclose(getattr(m, field), exp[field], rtol=0, atol=ATOL_EXACT,
                                   err_msg=field)
    assert float(m.min_tension) == pytest.approx(exp["min_tension"], abs=ATOL_EXACT)
    # The checks are not vacuous: the run reaches past the end of the move,
    # and the windows see something.
    assert cfg.duration > exp["t_end"] + 0.05
    if not exp["diverged"]:
        assert np.max(exp["overshoot"]) > 0
        assert exp["settling_time"] > 0
    else:
        assert exp["count"] == int(round(0.1 / cfg.Ts))  # diverged at the 2 -> 5 rad/s step
        np.testing.assert_allclose(m.settling_time, cfg.duration - exp["t_end"], atol=ATOL_EXACT)
    if cfg.plant == "cable_robot":
        assert np.isfinite(float(m.min_tension))
        if cfg.controller == "mpc":
            assert float(m.max_fk_residual) > 0


# ------------------------------------------------------------- golden numbers

# The same short runs, pinned (float64, fast-compiled, explicit gains above;
# recorded from this code; the robot MPC rows re-recorded when the FK's warm start
# became the advanced pose, 1 Newton step: they moved by <= 3e-7). A float64 run is
# deterministic on one platform; another XLA may reassociate sums (~1e-15 relative), which moves the metrics
# by as little unless it flips an encoder count (a reading within ~1e-15 of
# a quantisation boundary), so 1e-9 is both loose enough and a real pin:
# any change to a plant, law, sensor or metric moves these far more.
GOLDEN_RTOL = 1e-9
GOLDEN_ATOL = 1e-12  # for values that are exactly 0
GOLDEN = {
    'pendulum_velocity_mpc': dict(rms_error=0.6979049237389866, max_error=2.858190901861996, sse=85.23747445134612, overshoot=0.024023381327920923, settling_time=0.013999999999999985, rms_current=2.6664640386174425, rms_du=1.1025242034991338, min_tension=math.inf, diverged=False),
    'pendulum_velocity_pid': dict(rms_error=0.7551919563139808, max_error=2.9620242840565885, sse=99.80510590423405, overshoot=0.26497249019537383, settling_time=0.017999999999999988, rms_current=2.4636681240765834, rms_du=0.7268197285100478, min_tension=math.inf, diverged=False),
    'pendulum_velocity_diverged': dict(rms_error=0.6049423317420464, max_error=2.0, sse=18.297761236675203, overshoot=0.0, settling_time=0.14999999999999997, rms_current=2.52452168807452, rms_du=1.3018036889757358, min_tension=math.inf, diverged=True),
    'robot_velocity_mpc': dict(rms_error=0.4309468147618055, max_error=0.7720564249018969, sse=166.98756034424156, overshoot=0.06509585618954232, settling_time=0.09999999999999998, rms_current=0.8085816501546478, rms_du=0.4620683919606731, min_tension=-0.44663359608035097, diverged=False),
    'robot_position_mpc': dict(rms_error=0.007642546732257631, max_error=0.01314059654791322, sse=0.05225255969912744, overshoot=0.009862433164983031, settling_time=0.09999999999999998, rms_current=0.774401587302244, rms_du=0.27123403630640835, min_tension=0.4120574863836378, diverged=False),
    'robot_position_pid': dict(rms_error=0.0429839281050486, max_error=0.07262027456255282, sse=1.6613465965471952, overshoot=0.05042673133416997, settling_time=0.09999999999999998, rms_current=0.7532474176555222, rms_du=0.14784149724198767, min_tension=0.7536529028464976, diverged=False),
}


def _golden_row(m):
    return dict(rms_error=float(np.max(m.rms_error)), max_error=float(np.max(m.max_error)),
                sse=float(m.sse), overshoot=float(np.max(m.overshoot)),
                settling_time=float(m.settling_time), rms_current=float(np.mean(m.rms_current)),
                rms_du=float(np.mean(m.rms_du)), min_tension=float(m.min_tension),
                diverged=bool(m.diverged))


@pytest.mark.parametrize("name", list(CASES))
def test_golden_numbers(name):
    got = _golden_row(_run(name)[2])
    want = GOLDEN[name]
    assert got["diverged"] == want["diverged"]
    for k, v in want.items():
        if k != "diverged":
            assert got[k] == pytest.approx(v, rel=GOLDEN_RTOL, abs=GOLDEN_ATOL), k
