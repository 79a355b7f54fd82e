"""Linear stability of the closed loop (`jaxmpc stability SPEC`), and the
reference-preview study's plot.

The map. One control period of the closed loop, `rollout.loop_step` (sensor
without quantisation and without noise, the robot's forward kinematics, the
d-estimator, the controller, the current limit, the plant over T_s), is a
map x_{k+1} = G(x_k) of the loop state. `linearise` differentiates it with
`jax.jacfwd` at an operating point; the spectral radius rho = max |eig| of
the Jacobian says whether small perturbations grow (rho > 1) or decay.

Coordinates. The LoopState is flattened (`jax.flatten_util.ravel_pytree`) as
deviations from the operating point, except the two unit quaternions (plant
orientation, FK pose estimate), which use local coordinates phi:
q = quat_exp(phi) (x) q_op, and after the step phi' = 2 vec(q' (x) conj(q_op)) / w
(exact to first order, which is all a Jacobian needs). Left out, because they
feed nothing back: the loop's copy of the last current (a signal), the FK
estimate under the PID (which uses no model), and the MPC's parallel model
under disturbance = "prediction" (a free double integrator of the model's
acceleration: its eigenvalues sit at exactly 1). Robot: 36 states for the MPC
(plant 12, encoder 6, controller 12, FK pose 6), 36 for the PID (plant 12,
encoder 6, integrator, filtered derivative and last measurement 18).

Operating points.
  * Robot: held still at the trajectory's start pose. The reference is that
    pose's joint angles (through the model's geometry, as in the rollout) and
    zero velocity, the plant is at rest, and the controller is in its holding
    state (`rollout.initial_loop_state`: PID integrator preloaded, MPC d = 0).
  * Pendulum: turning at a constant speed (default 4 rad/s) through a given
    angle, with the reference moving with it. Every angle-like state at t_{k+1}
    is measured from the nominal state advanced by speed * T_s. Gravity makes
    the true nominal motion periodic, not constant. The Jacobian is taken at
    one phase (a frozen-phase linearisation). Over the phase, rho moves by less
    than 1e-4 at the default parameters (m g l_c T_s^2 / M ~ 1.5e-4 per step).
  * At these points every current is inside its limit, so the derivative of
    each clip (controller and loop) is 1. `Linearisation.u_margin` reports the
    distance to the limit.

Fixed point. With model mismatch, the nominal start is not an exact fixed
point: the MPC's model gravity is wrong, d settles at a non-zero value, and the
loop settles at a steady offset. It grows with the mismatch and with P1 ~ H_p^2:
up to 0.33 rad (6.7 mm of cable) at H_p = 40 with -50 % mass on the robot. The
default linearises at the nominal state. `fixed_point="newton"` first solves
G(x) = x by Newton's method with the same Jacobian (it finds the equilibrium
whether or not the loop is stable, which plain iteration of the map does not).
On the robot map (`sweeps/stability_robot.toml`, 4400 linearisations) the two
give rho equal to within 3.7e-5 in float32, and no variant changes side of 1.
The reason is that the operating point moves by at most a few millimetres of
pose. In float64 Newton reaches a residual of 1e-11, and rho moves by
8.1e-6 or less. In float32 Newton stalls at a residual of about 1e-3 from
rounding. Newton costs about 50 % more compile and seven times the run time,
so it is an option for checking, not the default. A velocity task or a moving
pendulum has no fixed point (with mismatch, the velocity offset drifts the
position), so Newton is refused there. The pendulum should not be linearised
at rest at all: the plant's Coulomb friction is smoothed by tanh(qd / 0.01
rad/s), so stiff at zero speed that the Jacobian depends on the speed built up
within one step.

Velocity tasks. A velocity loop does not regulate position: the n position
modes are marginal, with eigenvalues at 1, up to the weak dependence of the
gravity terms on the pose. The spectral radius leaves out the n eigenvalues
nearest 1 (`StabilityConfig.drop`; `rho_all` keeps every one).

The check. `validate` runs the nonlinear `rollout.rollout` (vmapped) for the
same variants, with quantisation on and off. By default it runs a 2 s hold of
the operating point, excited by 1e-6 rad of sensor noise so that an unstable
loop departs even from an exact equilibrium. `Metrics.diverged` alone is a
poor witness at a hold. The current limit bounds an unstable loop into a
limit cycle at the current limit (errors of 0.005-0.07 rad on the robot),
while a stable loop with mismatch reaches errors of up to 0.37 rad on its way
to its steady offset, so no error bound
separates the two. A run is therefore observed unstable when it diverged or when
its current sat at the limit in at least 10 % of the steps of its second
half. Confusion tables for both witnesses are written.

Example:
    $ jaxmpc stability sweeps/stability_robot.toml               # map only
    $ jaxmpc stability sweeps/stability_robot.toml --validate hold
    >>> from jaxmpc import rollout as ro, stability as st
    >>> cfg = ro.LoopConfig(plant="pendulum", task="velocity", quantize=False)
    >>> lin = st.linearise(cfg, ro.default_scenario(cfg))
    >>> rho, lam = st.spectral_radius(lin.J, drop=1)
"""

from __future__ import annotations

import dataclasses
import os
import time
import tomllib
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from jaxmpc import cable_robot, control, pendulum, sensors, sweep
from jaxmpc import rollout as ro

FIXED_POINTS = ("nominal", "newton")


@dataclass(frozen=True)
class StabilityConfig:
    """Static settings of the linearisation.

    Attributes:
      speed: the operating speed [rad/s]: the pendulum turns at this constant
        speed (None: 4 rad/s); the robot is held still (None or 0; a robot
        speed is refused).
      phase: the pendulum's angle at the linearisation [rad] (0: hanging down).
      fixed_point: "nominal" (linearise at the nominal operating state, the
        default) or "newton" (first solve G(x) = x by Newton's method with the
        same Jacobian, then linearise there; a hold in a position task only).
      newton_iterations: Newton steps of the fixed-point solve.
      drop: eigenvalues closest to 1 left out of the spectral radius
        (None: n joints for a velocity task, 0 for position).
      jacobian: "jacfwd" (`jax.jacfwd`: the tangent basis vmapped) or "map"
        (the same jvp columns one at a time through `lax.map`; equal to
        rounding, less memory, slower under a vmap over variants).
    """

    speed: float | None = None
    phase: float = 0.0
    fixed_point: str = "nominal"
    newton_iterations: int = 3
    drop: int | None = None
    jacobian: str = "jacfwd"

    def __post_init__(self):
        if self.fixed_point not in FIXED_POINTS:
            raise ValueError(
                f"fixed_point: got {self.fixed_point!r}; expected one of {FIXED_POINTS}")
        if self.jacobian not in ("jacfwd", "map"):
            raise ValueError(f"jacobian: got {self.jacobian!r}; expected 'jacfwd' or 'map'")
        if self.newton_iterations < 0:
            raise ValueError(f"newton_iterations: got {self.newton_iterations}; expected >= 0")
        if self.drop is not None and self.drop < 0:
            raise ValueError(f"drop: got {self.drop}; expected an integer >= 0 or None")

    def speed_for(self, cfg: ro.LoopConfig) -> float:
        """The operating speed [rad/s] for `cfg`'s plant."""
        if cfg.plant == "pendulum":
            return 4.0 if self.speed is None else float(self.speed)
        if self.speed not in (None, 0, 0.0):
            raise ValueError(
                f"speed: got {self.speed!r}; the robot is linearised at a held pose (0)")
        return 0.0

    def drop_for(self, cfg: ro.LoopConfig) -> int:
        """How many eigenvalues nearest 1 the spectral radius leaves out."""
        if self.drop is not None:
            return self.drop
        return cfg.n_joints if cfg.task == "velocity" else 0

    def method_for(self, cfg: ro.LoopConfig) -> str:
        """The fixed-point method for `cfg` (raises when "newton" does not apply)."""
        if self.fixed_point == "newton" and (cfg.task != "position" or self.speed_for(cfg) != 0):
            raise ValueError("fixed_point: 'newton' needs a hold (speed 0) in a position task; "
                             "a velocity task or a moving pendulum has no fixed point "
                             "(see the module docstring): use 'nominal'")
        return self.fixed_point


# ------------------------------------------------------------ quaternions


def _quat_conj(q):
    return q * jnp.array([1.0, -1.0, -1.0, -1.0], q.dtype)


def quat_log_local(q: jax.Array, q_op: jax.Array) -> jax.Array:
    """phi (3,) with q = exp(phi) (x) q_op to first order: 2 vec(q (x) conj(q_op)) / w."""
    dq = cable_robot.quat_multiply(q, _quat_conj(q_op))
    return 2.0 * dq[1:] / dq[0]


def quat_retract(phi: jax.Array, q_op: jax.Array) -> jax.Array:
    """q = exp(phi) (x) q_op (4,)."""
    return cable_robot.quat_multiply(cable_robot.quat_exp(phi), q_op)


# ------------------------------------------------------------ the chart


def _ctrl_fields(cfg: ro.LoopConfig) -> tuple[str, ...]:
    """The controller-state fields that are dynamic states of the loop.

    The MPC's parallel model (par_pos, par_vel) feeds nothing back under
    disturbance = "prediction": it is a free double integrator of the model
    acceleration, whose eigenvalues sit at exactly 1 and would swamp the
    spectral radius, so it is held at its operating value. (Under "parallel"
    the unused y_pred only adds eigenvalues at 0, and so do the dead copies of
    the last current; they are kept.)
    """
    if cfg.controller == "pid":
        return ("integral", "deriv", "last")
    if cfg.disturbance == "prediction":
        return ("u_prev", "y_pred")
    return ("u_prev", "y_pred", "par_pos", "par_vel")


def to_tangent(cfg: ro.LoopConfig, state: ro.LoopState, op: ro.LoopState) -> dict:
    """Local coordinates (a dict of arrays) of `state` around `op`: plain
    differences, and for the quaternions (plant orientation and the FK pose
    estimate) phi = 2 vec(q (x) conj(q_op)) / w.

    Left out: LoopState.u_prev (a signal only), the FK estimate for the PID (it
    does not use it) and the dead parallel model (see `_ctrl_fields`).
    """
    t = {}
    if cfg.plant == "pendulum":
        t["plant.q"] = state.plant.q - op.plant.q
        t["plant.qd"] = state.plant.qd - op.plant.qd
    else:
        t["plant.position"] = state.plant.position - op.plant.position
        t["plant.phi"] = quat_log_local(state.plant.quat, op.plant.quat)
        t["plant.velocity"] = state.plant.velocity - op.plant.velocity
        t["plant.omega"] = state.plant.angular_velocity - op.plant.angular_velocity
    t["encoder.last_angle"] = state.encoder.last_angle - op.encoder.last_angle
    for f in _ctrl_fields(cfg):
        t[f"ctrl.{f}"] = getattr(state.ctrl, f) - getattr(op.ctrl, f)
    if cfg.plant == "cable_robot" and cfg.controller == "mpc":
        t["pose.position"] = state.pose[0] - op.pose[0]
        t["pose.phi"] = quat_log_local(state.pose[1], op.pose[1])
    return t


def from_tangent(cfg: ro.LoopConfig, t: dict, op: ro.LoopState) -> ro.LoopState:
    """The LoopState at local coordinates `t` around `op` (inverse of `to_tangent`;
    the left-out leaves take their operating values)."""
    if cfg.plant == "pendulum":
        plant = op.plant._replace(q=op.plant.q + t["plant.q"], qd=op.plant.qd + t["plant.qd"])
    else:
        plant = op.plant._replace(
            position=op.plant.position + t["plant.position"],
            quat=quat_retract(t["plant.phi"], op.plant.quat),
            velocity=op.plant.velocity + t["plant.velocity"],
            angular_velocity=op.plant.angular_velocity + t["plant.omega"])
    encoder = op.encoder._replace(last_angle=op.encoder.last_angle + t["encoder.last_angle"])
    ctrl = op.ctrl._replace(**{f: getattr(op.ctrl, f) + t[f"ctrl.{f}"] for f in _ctrl_fields(cfg)})
    pose = op.pose
    if cfg.plant == "cable_robot" and cfg.controller == "mpc":
        pose = (op.pose[0] + t["pose.position"], quat_retract(t["pose.phi"], op.pose[1]))
    return op._replace(plant=plant, encoder=encoder, ctrl=ctrl, pose=pose)


# ------------------------------------------------------ operating points


class OperatingPoint(NamedTuple):
    """The nominal loop state at step k and k + 1, and the target at step k.

    Attributes:
      state: LoopState at t_k; next_state: the nominal LoopState at t_{k+1}
        (equal to `state` at a hold; angle-like states advanced by
        speed * Ts for the pendulum); target: control.Target at t_k.
    """

    state: ro.LoopState
    next_state: ro.LoopState
    target: control.Target


def _pendulum_point(cfg, sc, controller, speed, phase,
                    dtype) -> tuple[ro.LoopState, control.Target]:
    p = sc.plant
    q = jnp.full((1,), phase, dtype)
    qd = jnp.full((1,), speed, dtype)
    friction = p.coulomb_friction * jnp.tanh(qd / p.coulomb_velocity_scale)
    u_hold = (pendulum.bias(p, q, qd) + friction) / p.torque_constant
    n = 1
    obs = control.Observation(q, qd, jnp.zeros((n, n), dtype), jnp.zeros(n, dtype))
    ctrl = controller.init(obs, u_hold)
    state = ro.LoopState(pendulum.PendulumState(q, qd), sensors.EncoderState(q - speed * cfg.Ts),
                         ctrl, (), u_hold)
    steps = jnp.arange(1, cfg.hp_max + 1, dtype=dtype)[:, None]
    target = control.Target(q, qd, q + steps * (speed * cfg.Ts),
                            jnp.broadcast_to(qd, (cfg.hp_max, n)))
    return state, target


def operating_point(cfg: ro.LoopConfig, sc: ro.Scenario, scfg: StabilityConfig,
                    controller: control.Controller | None = None) -> OperatingPoint:
    """The nominal operating point of the loop (see the module docstring).

    Robot: held still at the trajectory's start pose; the reference is that
    pose's joint angles (through the model's geometry, as in the rollout) and
    zero velocity; the plant at rest; the controller in its holding state
    (`rollout.initial_loop_state`). Pendulum: turning at `speed` through
    angle `phase`, the current that sustains the speed at that angle applied,
    the reference moving with it.
    """
    controller = controller or ro.build_controller(cfg, sc)
    dtype = sc.model.mass.dtype
    speed = scfg.speed_for(cfg)
    if cfg.plant == "pendulum":
        state, target = _pendulum_point(cfg, sc, controller, speed, scfg.phase, dtype)
        nxt, _ = _pendulum_point(cfg, sc, controller, speed, scfg.phase + speed * cfg.Ts, dtype)
        return OperatingPoint(state, nxt, target)
    plant = ro.plant_functions(cfg)
    state = ro.initial_loop_state(cfg, sc, plant, controller)
    quat = jnp.array([1.0, 0.0, 0.0, 0.0], dtype)
    theta = cable_robot.inverse_kinematics(sc.model, sc.reference.start.astype(dtype), quat)
    n = cfg.n_joints
    zero = jnp.zeros(n, dtype)
    target = control.Target(theta, zero, jnp.broadcast_to(theta, (cfg.hp_max, n)),
                            jnp.zeros((cfg.hp_max, n), dtype))
    return OperatingPoint(state, state, target)


# ------------------------------------------------------------ the map


class Linearisation(NamedTuple):
    """The closed-loop one-step map linearised at its operating point.

    Attributes:
      J: (m, m) Jacobian dx_{k+1}/dx_k in local coordinates.
      residual: () max |G(x) - x| at the linearisation point (0 at an exact
        fixed point; the nominal point's own residual under "nominal").
      residual0: () the same at the nominal point (before any Newton step).
      offset: () max |theta - theta_ref| at the linearisation point [rad].
      u_margin: () min over joints of current_limit - |u| at that point [A]
        (> 0: the clips are inactive and their derivative is 1).
    """

    J: jax.Array
    residual: jax.Array
    residual0: jax.Array
    offset: jax.Array
    u_margin: jax.Array


def one_step_map(cfg: ro.LoopConfig, sc: ro.Scenario, scfg: StabilityConfig):
    """(G, x0, unravel): G(x) (m,) -> (m,) is `rollout.loop_step` in local
    coordinates around the operating point (x = 0 is the nominal state at
    t_k; G's output is measured from the nominal state at t_{k+1}), with no
    sensor noise (key None). `cfg.quantize` should be False."""
    controller = ro.build_controller(cfg, sc)
    plant = ro.plant_functions(cfg)
    op = operating_point(cfg, sc, scfg, controller)
    x0, unravel = ravel_pytree(to_tangent(cfg, op.state, op.state))

    def step(x):
        state = from_tangent(cfg, unravel(x), op.state)
        nxt, sig = ro.loop_step(cfg, sc, plant, controller, state, op.target, None)
        return ravel_pytree(to_tangent(cfg, nxt, op.next_state))[0], sig

    return step, jnp.zeros_like(x0), unravel, op


def linearise(cfg: ro.LoopConfig, sc: ro.Scenario, scfg: StabilityConfig = StabilityConfig()
              ) -> Linearisation:
    """Jacobian of the closed-loop one-step map (`jax.jacfwd`), at the fixed
    point found by Newton's method or at the nominal point (`scfg.fixed_point`).

    Pure and unbatched: vmap it over scenarios. Eigenvalues: `spectral_radius`.
    """
    if cfg.quantize:
        cfg = cfg.replace(quantize=False)
    G, x0, _, op = one_step_map(cfg, sc, scfg)

    def value_and_jac(x):
        if scfg.jacobian == "jacfwd":
            def f(x):
                y, sig = G(x)
                return y, (y, sig)

            J, (y, sig) = jax.jacfwd(f, has_aux=True)(x)
            return y, J, sig
        # The same forward-mode columns, one jvp at a time (lax.map): an
        # identical Jacobian that compiles about twice as fast on the robot.
        y, sig = G(x)
        cols = jax.lax.map(lambda v: jax.jvp(lambda z: G(z)[0], (x,), (v,))[1],
                           jnp.eye(x.shape[0], dtype=x.dtype))
        return y, cols.T, sig

    method = scfg.method_for(cfg)
    steps = scfg.newton_iterations if method == "newton" else 0
    eye = jnp.eye(x0.shape[0], dtype=x0.dtype)

    def body(carry, i):
        # Evaluates G and J at the carried x (traced once), then takes a Newton
        # step; the last pass's step is discarded, so J belongs to the x kept.
        x, best = carry
        y, J, sig = value_and_jac(x)
        res = jnp.max(jnp.abs(y - x))
        ok = jnp.all(jnp.isfinite(J)) & jnp.isfinite(res) & ((i == 0) | (res <= best[1]))
        best = jax.tree_util.tree_map(lambda a, b: jnp.where(ok, a, b),
                                      (x, res, J, y, sig), best)
        dx = jnp.linalg.solve(best[2] - eye, -(best[3] - best[0]))
        return (best[0] + dx, best), res

    y0, J0, sig0 = jax.eval_shape(value_and_jac, x0)
    zeros = lambda s: jnp.zeros(s.shape, s.dtype)  # noqa: E731
    best0 = (x0, jnp.asarray(jnp.inf, x0.dtype), zeros(J0), zeros(y0),
             jax.tree_util.tree_map(zeros, sig0))
    (_, (x, _, J, y, sig)), history = jax.lax.scan(body, (x0, best0), jnp.arange(steps + 1))
    res0 = history[0]
    residual = jnp.max(jnp.abs(y - x))
    offset = jnp.max(jnp.abs(sig["theta"] - op.target.pos))
    u_margin = jnp.min(sc.model.current_limit - jnp.abs(sig["u"]))
    return Linearisation(J, residual, res0, offset, u_margin)


def eigenvalues(J: np.ndarray) -> np.ndarray:
    """Eigenvalues (..., m) of a (batch of) Jacobian(s), in float64 numpy on the host."""
    return np.linalg.eigvals(np.asarray(J, np.float64))


def spectral_radius(J: np.ndarray, drop: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(rho (...,), dominant eigenvalue (...,) complex) of J (..., m, m),
    leaving out the `drop` eigenvalues closest to 1 (the marginal position
    modes of a velocity task). Non-finite Jacobians give rho = nan."""
    J = np.asarray(J, np.float64)
    batch = J.shape[:-2]
    flat = J.reshape((-1,) + J.shape[-2:])
    rho = np.full(flat.shape[0], np.nan)
    dom = np.full(flat.shape[0], np.nan + 0j)
    ok = np.all(np.isfinite(flat), axis=(1, 2))
    if np.any(ok):
        lam = np.linalg.eigvals(flat[ok])
        if drop:
            order = np.argsort(np.abs(lam - 1.0), axis=1)
            lam = np.take_along_axis(lam, order[:, drop:], axis=1)
        idx = np.argmax(np.abs(lam), axis=1)
        dom[ok] = lam[np.arange(lam.shape[0]), idx]
        rho[ok] = np.abs(dom[ok])
    return rho.reshape(batch), dom.reshape(batch)


# ------------------------------------------------------------ over a spec


def load_stability_spec(path: str | Path) -> tuple[sweep.SweepSpec, dict]:
    """A sweep spec plus its optional `[stability]` table (removed before the
    sweep validation): keys speed, phase, fixed_point, newton_iterations,
    drop, jacobian (StabilityConfig) and validate_* (see `ValidationConfig`)."""
    text = Path(path).read_text()
    try:
        tree = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{Path(path).name}: not valid TOML: {e}") from None
    extra = tree.pop("stability", {})
    if not isinstance(extra, dict):
        raise ValueError("stability: expected a table")
    allowed = {f.name for f in dataclasses.fields(StabilityConfig)} | {
        f"validate_{f.name}" for f in dataclasses.fields(ValidationConfig)}
    for key in extra:
        if key not in allowed:
            raise ValueError(f"stability.{key}: unknown key; allowed: {sorted(allowed)}")
    return sweep.parse_spec(tree, text, base_dir=Path(path).parent), extra


def _cfg(spec: sweep.SweepSpec, controller: str, static: dict, **changes) -> ro.LoopConfig:
    rate = float(static.get("servo_rate_hz", 500.0))
    extra = {k: v for k, v in static.items() if k != "servo_rate_hz"}
    return sweep.loop_config(spec.plant, spec.task, controller, spec.duration, rate, spec.backend,
                             {**spec.loop, **changes}, **extra)


def _dynamic_axes(spec: sweep.SweepSpec) -> list[str]:
    return [a for a in list(spec.grid) + list(spec.random) if a not in sweep.STATIC_AXES]


def _jobs(spec: sweep.SweepSpec, table: dict, chunk: int):
    """(controller, static, rows, padded rows) per compiled chunk."""
    for controller in spec.controllers:
        for static, rows in sweep._groups(spec, table):
            for start in range(0, len(rows), chunk):
                part = rows[start:start + chunk]
                yield controller, static, part, np.concatenate(
                    [part, np.full(chunk - len(part), part[-1])])


def _values(table: dict, padded: np.ndarray, dynamic: list[str], dtype) -> dict:
    values = {a: jnp.asarray(table[a][padded], dtype) for a in dynamic}
    values["variant"] = jnp.asarray(padded, jnp.int32)
    return values


def _axis_columns(spec, table, rows) -> dict:
    cols = {"variant": rows}
    for a in list(spec.grid) + list(spec.random):
        cols[a] = table[a][rows]
    return cols


def stability_map(spec: sweep.SweepSpec, scfg: StabilityConfig = StabilityConfig(), *,
                  chunk_size: int | None = None, progress: bool = False,
                  compile_workers: int | None = None):
    """Linearises every (variant, controller) of `spec` and returns a pandas
    DataFrame, one row each, and the timings.

    Columns: the variant's axis values, controller, rho (spectral radius after
    dropping `scfg.drop_for` eigenvalues nearest 1), rho_all (no drop),
    lam_re, lam_im (the dominant eigenvalue), f_osc [Hz] (its frequency,
    |arg lam| / (2 pi Ts)), residual, residual0, offset [rad], u_margin [A],
    predicted_unstable (rho > 1), fixed_point (the method used), n_states.

    Args:
      chunk_size: variants per compiled call (default: the spec's).
      compile_workers: threads compiling the (controller, group) functions
        (default: the CPU count).
    Returns:
      (DataFrame, {"compile_s": ... (tracing included), "run_s": ..., "eig_s": ...}).
    """
    import pandas as pd

    table = sweep.variant_table(spec)
    dynamic = _dynamic_axes(spec)
    chunk = min(chunk_size or spec.chunk_size, spec.n_variants)
    dtype = jnp.result_type(float)
    jobs = list(_jobs(spec, table, chunk))
    timing = {"compile_s": 0.0, "run_s": 0.0, "eig_s": 0.0}
    # One compiled function per (controller, static group). They are traced
    # here and compiled concurrently: XLA compiles off the GIL, and the robot's
    # compile (about 60 s for MPC + PID on an idle 2-core CPU) is the bulk of
    # the map's time.
    t = time.perf_counter()
    lowered: dict = {}
    for controller, static, rows, padded in jobs:
        key = (controller, tuple(static.items()))
        if key not in lowered:
            cfg = _cfg(spec, controller, static, quantize=False)
            base = sweep.base_scenario(spec, cfg)
            fn = jax.jit(jax.vmap(lambda v, cfg=cfg, base=base: linearise(
                cfg, sweep.build_scenario(spec, cfg, base, v), scfg)))
            lowered[key] = fn.lower(_values(table, padded, dynamic, dtype))
    workers = max(1, min(len(lowered), compile_workers or os.cpu_count() or 1))
    with ThreadPoolExecutor(workers) as pool:
        fns = dict(zip(lowered, pool.map(lambda low: low.compile(), lowered.values())))
    timing["compile_s"] = time.perf_counter() - t
    frames = []
    for controller, static, rows, padded in jobs:
        cfg = _cfg(spec, controller, static, quantize=False)
        key = (controller, tuple(static.items()))
        values = _values(table, padded, dynamic, dtype)
        t = time.perf_counter()
        lin = jax.tree_util.tree_map(lambda x: np.asarray(x)[: len(rows)],
                                     jax.block_until_ready(fns[key](values)))
        timing["run_s"] += time.perf_counter() - t
        t = time.perf_counter()
        rho, dom = spectral_radius(lin.J, scfg.drop_for(cfg))
        rho_all, _ = spectral_radius(lin.J)
        timing["eig_s"] += time.perf_counter() - t
        cols = _axis_columns(spec, table, rows)
        cols.update({k: np.full(len(rows), v, dtype=object) for k, v in static.items()})
        cols.update(
            controller=np.full(len(rows), controller, dtype=object), rho=rho, rho_all=rho_all,
            lam_re=dom.real, lam_im=dom.imag,
            f_osc=np.abs(np.angle(dom)) / (2 * np.pi * cfg.Ts),
            residual=lin.residual.astype(np.float64), residual0=lin.residual0.astype(np.float64),
            offset=lin.offset.astype(np.float64), u_margin=lin.u_margin.astype(np.float64),
            predicted_unstable=rho > 1.0,
            fixed_point=np.full(len(rows), scfg.method_for(cfg), dtype=object),
            n_states=np.full(len(rows), lin.J.shape[-1]))
        frames.append(pd.DataFrame(cols))
        if progress:
            print(f"   {controller} {static or ''}: {len(rows)} variants linearised", flush=True)
    return pd.concat(frames, ignore_index=True), timing


# ------------------------------------------------------------ simulation check


@dataclass(frozen=True)
class ValidationConfig:
    """The nonlinear check of the predicted stability.

    Attributes:
      mode: "hold" (the operating point itself: the reference held at the
        start pose, or the pendulum's constant speed) or "trajectory" (the
        spec's own reference).
      duration: simulated time [s] (None: 2 s for a hold, the spec's
        duration for a trajectory).
      noise_std: sensor angle noise [rad] that excites the loop, so that an
        unstable loop departs even from an exact equilibrium.
      error_bound: the rollout's divergence bound [rad or rad/s] (None: the
        spec's, else LoopConfig's default).
      quantize: the encoder settings to run, a tuple of bools.
      saturation_fraction: a run whose current sits at the limit (on some
        joint) in at least this fraction of the steps of its second half is
        observed unstable, like a diverged one: saturation bounds an unstable
        loop into a limit cycle inside any useful error bound, while a stable
        loop only touches the limit on rare noise peaks.
    """

    mode: str = "hold"
    duration: float | None = None
    noise_std: float = 1e-6
    error_bound: float | None = None
    quantize: tuple = (False, True)
    saturation_fraction: float = 0.1

    def __post_init__(self):
        if self.mode not in ("hold", "trajectory"):
            raise ValueError(f"mode: got {self.mode!r}; expected 'hold' or 'trajectory'")


def _hold_reference(cfg: ro.LoopConfig, reference, scfg: StabilityConfig):
    """The operating point as a rollout reference."""
    if cfg.plant == "pendulum":
        speed = scfg.speed_for(cfg)
        steps = jnp.full((1,), speed, reference.velocity_steps.dtype)
        return dataclasses.replace(reference, velocity_steps=steps)
    return dataclasses.replace(reference, end=reference.start)


def _summary(cfg: ro.LoopConfig, m: ro.Metrics, limit) -> dict:
    """What the check reads from one rollout (traces reduced inside the jit)."""
    tr = m.traces
    T = tr.y.shape[0]
    tail = tr.y[T // 2:]
    # Saturation in the second half only: a start-up transient may saturate a
    # stable loop (the pendulum spinning up to speed).
    at_limit = jnp.any(jnp.abs(tr.u[T // 2:]) >= limit * (1 - 1e-6), axis=-1)
    return dict(diverged=m.diverged, saturated_frac=jnp.mean(at_limit.astype(tr.u.dtype)),
                max_error=jnp.max(m.max_error), rms_du=jnp.mean(m.rms_du),
                min_tension=m.min_tension,
                tail_swing=jnp.max(jnp.max(tail, axis=0) - jnp.min(tail, axis=0)))


def validate(spec: sweep.SweepSpec, scfg: StabilityConfig = StabilityConfig(),
             vcfg: ValidationConfig = ValidationConfig(), *, chunk_size: int | None = None,
             progress: bool = False):
    """Runs the nonlinear rollout (`rollout.rollout`, vmapped) for every
    (variant, controller, quantize) and returns (DataFrame, seconds).

    Columns: the axis values, controller, quantize, diverged (Metrics.diverged
    at the bound), saturated_frac (the fraction of the second half's steps in
    which some |u| is at the current limit), max_error,
    rms_du, min_tension, tail_swing (peak-to-peak of the tracked signal over
    the second half of the run, worst joint), unstable_observed
    (diverged, or saturated_frac >= `vcfg.saturation_fraction`).
    """
    import pandas as pd

    table = sweep.variant_table(spec)
    dynamic = _dynamic_axes(spec)
    chunk = min(chunk_size or spec.chunk_size, spec.n_variants)
    dtype = jnp.result_type(float)
    duration = vcfg.duration or (2.0 if vcfg.mode == "hold" else spec.duration)
    bound = vcfg.error_bound if vcfg.error_bound is not None else spec.loop.get("error_bound")
    fns: dict = {}
    frames = []
    t0 = time.perf_counter()
    for quantize in vcfg.quantize:
        for controller, static, rows, padded in _jobs(spec, table, chunk):
            cfg = _cfg(spec, controller, static, quantize=bool(quantize), traces=True,
                       error_bound=bound)
            cfg = cfg.replace(duration=duration)
            key = (quantize, controller, tuple(static.items()))
            if key not in fns:
                base = sweep.base_scenario(spec, cfg)

                def one(v, cfg=cfg, base=base):
                    sc = sweep.build_scenario(spec, cfg, base, v)
                    if vcfg.mode == "hold":
                        sc = sc._replace(reference=_hold_reference(cfg, sc.reference, scfg))
                    sc = sc._replace(sensor=sc.sensor._replace(
                        noise_std=jnp.maximum(sc.sensor.noise_std, vcfg.noise_std)))
                    return _summary(cfg, ro.rollout(cfg, sc), sc.model.current_limit)

                fns[key] = jax.jit(jax.vmap(one))
            out = fns[key](_values(table, padded, dynamic, dtype))
            out = {k: np.asarray(v)[: len(rows)] for k, v in out.items()}
            cols = _axis_columns(spec, table, rows)
            cols.update({k: np.full(len(rows), v, dtype=object) for k, v in static.items()})
            cols.update(controller=np.full(len(rows), controller, dtype=object),
                        quantize=np.full(len(rows), bool(quantize)), **out)
            cols["unstable_observed"] = out["diverged"] | (
                out["saturated_frac"] >= vcfg.saturation_fraction)
            frames.append(pd.DataFrame(cols))
            if progress:
                print(f"   rollout {controller} quantize={quantize} {static or ''}: "
                      f"{len(rows)} variants", flush=True)
    return pd.concat(frames, ignore_index=True), time.perf_counter() - t0


def confusion(pred, observed) -> dict:
    """Counts of (predicted unstable, observed) as a dict: tp (rho > 1 and
    observed), fp (rho > 1, not observed), fn (rho <= 1, observed), tn, and
    agreement = (tp + tn) / total."""
    pred, observed = np.asarray(pred, bool), np.asarray(observed, bool)
    tp = int(np.sum(pred & observed))
    fp = int(np.sum(pred & ~observed))
    fn = int(np.sum(~pred & observed))
    tn = int(np.sum(~pred & ~observed))
    return dict(tp=tp, fp=fp, fn=fn, tn=tn, agreement=(tp + tn) / max(tp + fp + fn + tn, 1))


def agreement_table(merged, observed: str = "unstable_observed"):
    """One confusion row per (controller, quantize) of a merged map/validation
    table (columns predicted_unstable, `observed`)."""
    import pandas as pd

    rows = []
    for (ctrl, q), g in merged.groupby(["controller", "quantize"], sort=True):
        rows.append(dict(controller=ctrl, quantize=bool(q), observed=observed,
                         **confusion(g["predicted_unstable"], g[observed])))
    return pd.DataFrame(rows)


# ------------------------------------------------------------ plots


def _nominal_value(values: np.ndarray) -> float:
    """The grid value closest to 0 (no mismatch)."""
    values = np.unique(values)
    return float(values[np.argmin(np.abs(values))])


def map_axes(df) -> list[str]:
    """The mismatch axes of a map table: numeric axis columns other than Hp
    with more than one value."""
    skip = {"variant", "controller", "Hp", "rho", "rho_all", "lam_re", "lam_im", "f_osc",
            "residual", "residual0", "offset", "u_margin", "predicted_unstable", "fixed_point",
            "n_states", "quantize"}
    from pandas.api.types import is_bool_dtype, is_numeric_dtype

    return [c for c in df.columns if c not in skip and is_numeric_dtype(df[c])
            and not is_bool_dtype(df[c]) and df[c].nunique() > 1]


def plot_map(df, out_dir: str | Path, observed=None, *, vmin: float = 0.5,
             vmax: float = 1.5) -> list[Path]:
    """Heatmaps of rho over H_p x each mismatch axis, one PNG per axis, with a
    row of panels per controller: the other axes at their value nearest 0,
    and the worst case (max rho) over the other axes. The predicted boundary
    rho = 1 is drawn as a contour; with `observed` (a validation table) the
    variants observed unstable (at the nominal others) are marked: x without
    quantisation, + with.

    Returns the written paths.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import TwoSlopeNorm

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    if "Hp" not in df.columns:
        return written
    axes = map_axes(df)
    controllers = sorted(df["controller"].unique())
    norm = TwoSlopeNorm(vcenter=1.0, vmin=vmin, vmax=vmax)
    for axis in axes:
        others = [a for a in axes if a != axis]
        fig, panels = plt.subplots(len(controllers), 2, figsize=(11, 3.6 * len(controllers)),
                                   squeeze=False)
        for r, ctrl in enumerate(controllers):
            g = df[df["controller"] == ctrl]
            nominal = g
            for o in others:
                nominal = nominal[nominal[o] == _nominal_value(g[o])]
            for c, (sub, how) in enumerate(((nominal, "others at nominal"),
                                             (g, "worst case over " + (", ".join(others) or "-")))):
                piv = sub.pivot_table(index=axis, columns="Hp", values="rho", aggfunc="max")
                hp, ys, Z = piv.columns.to_numpy(float), piv.index.to_numpy(float), piv.to_numpy()
                ax = panels[r, c]
                im = ax.pcolormesh(hp, ys, np.clip(Z, vmin, vmax), norm=norm, cmap="RdBu_r",
                                   shading="nearest")
                if Z.shape[0] > 1 and Z.shape[1] > 1 and np.nanmin(Z) < 1 < np.nanmax(Z):
                    ax.contour(hp, ys, Z, levels=[1.0], colors="k", linewidths=1.8)
                if np.nanmax(Z) - np.nanmin(Z) < 1e-6:
                    ax.text(0.5, 0.5, f"rho = {np.nanmax(Z):.5f} everywhere", ha="center",
                            va="center", transform=ax.transAxes)
                if observed is not None and c == 0:
                    obs = observed[observed["controller"] == ctrl]
                    for o in others:
                        obs = obs[obs[o] == _nominal_value(g[o])]
                    drawn = False
                    for q, marker in ((False, "x"), (True, "+")):
                        hit = obs[(obs["quantize"] == q) & obs["unstable_observed"]]
                        if len(hit):
                            drawn = True
                            ax.scatter(hit["Hp"], hit[axis], marker=marker, s=14, c="k",
                                       linewidths=0.8,
                                       label=f"observed unstable ({'quantised' if q else 'exact'})")
                    if drawn:
                        ax.legend(loc="upper right", fontsize=7)
                ax.set_xlabel("H_p")
                ax.set_ylabel(axis + " (relative error)")
                ax.set_title(f"{ctrl}: rho, {how}", fontsize=9)
                fig.colorbar(im, ax=ax, label="spectral radius (clipped)")
        fig.suptitle("Closed-loop spectral radius; black line: predicted boundary rho = 1")
        fig.tight_layout()
        p = out / f"stability_map_{axis.replace('.', '_')}.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        written.append(p)
    if not axes:  # Hp only: rho against Hp
        fig, ax = plt.subplots(figsize=(6, 4))
        for ctrl in controllers:
            g = df[df["controller"] == ctrl].sort_values("Hp")
            ax.plot(g["Hp"], g["rho"], "o-", ms=3, label=ctrl)
        ax.axhline(1.0, color="k", lw=1)
        ax.set_xlabel("H_p")
        ax.set_ylabel("spectral radius")
        ax.legend()
        fig.tight_layout()
        p = out / "stability_map_Hp.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        written.append(p)
    return written


# ------------------------------------------------------------ preview study


PREVIEW_METRICS = (("rms_error", "RMS tracking error"), ("rms_du", "RMS du [A]"),
                   ("overshoot", "overshoot"), ("min_tension", "min cable tension [N]"))


def _others_nominal(df, axes):
    """The rows of `df` whose every axis in `axes` is at its value nearest 0."""
    for a in axes:
        df = df[df[a] == _nominal_value(df[a])]
    return df


def preview_table(results: str | Path, nominal: bool = True):
    """Per (reference, H_p): each metric of `PREVIEW_METRICS` for the MPC rows
    that did not diverge, and the count of diverged rows (a pandas DataFrame).

    With `nominal`, the other numeric axes (e.g. a model error) are held at
    their value nearest 0 and `<metric>_lo` / `<metric>_hi` give the range over
    them; otherwise the metrics are medians over them. `results` is a sweep's
    folder, its results.parquet or the loaded DataFrame, with "reference" and
    "Hp" axes.
    """
    from jaxmpc import report

    df = results if hasattr(results, "columns") else report.load(results)
    if "reference" not in df.columns or "Hp" not in df.columns:
        raise ValueError(f"{results}: expected a sweep with 'reference' and 'Hp' axes")
    df = df[df["controller"] == "mpc"]
    from pandas.api.types import is_numeric_dtype

    others = [a for a in report._axes(df) if a not in ("Hp", "reference")
              and is_numeric_dtype(df[a])]
    ok = df[df["status"] != "diverged"]
    cols = [m for m, _ in PREVIEW_METRICS if m in df.columns]
    keys = ["reference", "Hp"]
    if nominal:
        table = _others_nominal(ok, others).groupby(keys)[cols].median()
        lo, hi = ok.groupby(keys)[cols].min(), ok.groupby(keys)[cols].max()
        for m in cols:
            table[m + "_lo"], table[m + "_hi"] = lo[m], hi[m]
    else:
        table = ok.groupby(keys)[cols].median()
    table["diverged"] = df.groupby(keys)["diverged"].sum()
    return table.reset_index()


def preview_plot(results: str | Path, out_png: str | Path) -> Path:
    """Linear extrapolation (eq. 30) against true reference preview across
    H_p: RMS error, RMS du, overshoot and minimum cable tension of the MPC
    (lines: the other axes, e.g. model error, at nominal; bands: their range;
    diverged runs left out), from a sweep's results (folder, parquet or
    DataFrame, as `preview_table`). Returns the path.

    Small on purpose, so that it can move into `jaxmpc.report` as it is.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    table = preview_table(results)
    metrics = [(m, label) for m, label in PREVIEW_METRICS if m in table.columns]
    rows = (len(metrics) + 1) // 2
    fig, axes = plt.subplots(rows, 2, figsize=(9.5, 3.4 * rows), squeeze=False)
    for ax in axes.flat[len(metrics):]:
        ax.set_visible(False)
    for ax, (m, label) in zip(axes.flat, metrics):
        for ref, style, colour in (("linear", "o-", "C0"), ("preview", "s-", "C3")):
            g = table[table["reference"] == ref].sort_values("Hp")
            if not len(g):
                continue
            ax.plot(g["Hp"], g[m], style, ms=3.5, color=colour, label=ref)
            if m + "_lo" in g.columns:
                ax.fill_between(g["Hp"], g[m + "_lo"], g[m + "_hi"], color=colour, alpha=0.15,
                                lw=0)
        if m in ("rms_error", "rms_du") and (table[[c for c in table.columns
                                                    if c.startswith(m)]] > 0).all().all():
            ax.set_yscale("log")
        if m == "min_tension":
            ax.axhline(0.0, color="k", lw=0.8)
        ax.set_xlabel("H_p")
        ax.set_title(label, fontsize=10)
        ax.legend(fontsize=8)
    fig.suptitle("MPC with linear reference extrapolation vs true preview "
                 "(band: range over the other axes)", fontsize=10)
    fig.tight_layout()
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


# ------------------------------------------------------------ CLI


def _markdown(df) -> str:
    cols = list(df.columns)
    fmt = lambda v: f"{v:.3f}" if isinstance(v, float) else str(v)  # noqa: E731
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(fmt(v) for v in row) + " |" for row in df.itertuples(index=False)]
    return "\n".join(lines)


def map_summary(df) -> str:
    """Per controller: the spectral-radius range, the unstable count and, per
    H_p, whether some variant is predicted unstable."""
    lines = []
    for ctrl, g in df.groupby("controller", sort=True):
        lines.append(f"{ctrl}: {len(g)} variants, rho in [{g['rho'].min():.4f}, "
                     f"{g['rho'].max():.4f}], predicted unstable: "
                     f"{int(g['predicted_unstable'].sum())}")
        if "Hp" in g.columns and ctrl == "mpc":
            by = g.groupby("Hp")["rho"].agg(["min", "max"])
            unstable = by.index[by["max"] > 1].to_numpy()
            lines.append(f"   H_p with some unstable variant: {unstable.tolist()}")
    return "\n".join(lines)


def add_stability_arguments(parser):
    """Adds the `jaxmpc stability SPEC` options to an argparse parser."""
    parser.add_argument("spec", help="sweep spec (TOML), e.g. sweeps/stability_robot.toml; an "
                                     "optional [stability] table sets the defaults below")
    parser.add_argument("--out", default="results",
                        help="parent folder (default: results/); files go to OUT/<name>_stability")
    parser.add_argument("--fixed-point", choices=FIXED_POINTS, default=None,
                        help="linearise at the nominal point (default) or at the Newton "
                             "fixed point")
    parser.add_argument("--speed", type=float, default=None,
                        help="pendulum operating speed [rad/s] (default 4)")
    parser.add_argument("--validate", choices=("none", "hold", "trajectory"), default=None,
                        help="also run the nonlinear rollouts and report the agreement "
                             "(default: none)")
    parser.add_argument("--duration", type=float, default=None,
                        help="validation run length [s] (default: 2 s hold, spec's trajectory)")
    parser.add_argument("--noise", type=float, default=None,
                        help="validation sensor noise [rad] (default 1e-6)")
    parser.add_argument("--bound", type=float, default=None,
                        help="validation divergence bound (default: the spec's or LoopConfig's)")
    parser.add_argument("--chunk-size", type=int, default=None, help="variants per compiled call")
    parser.add_argument("--x64", action="store_true", help="run in float64")
    return parser


def main_stability(args) -> int:
    """Entry point of `jaxmpc stability SPEC`: writes OUT/<name>_stability/
    stability.parquet (+ .csv), stability_map_<axis>.png and summary.json,
    and with --validate: validation.parquet, agreement.csv / agreement.md."""
    import json

    import pandas as pd

    if args.x64:
        jax.config.update("jax_enable_x64", True)
    t_start = time.perf_counter()
    spec, extra = load_stability_spec(args.spec)
    s_keys = {f.name for f in dataclasses.fields(StabilityConfig)}
    skw = {k: v for k, v in extra.items() if k in s_keys}
    if args.fixed_point is not None:
        skw["fixed_point"] = args.fixed_point
    if args.speed is not None:
        skw["speed"] = args.speed
    scfg = StabilityConfig(**skw)
    vkw = {k[len("validate_"):]: v for k, v in extra.items() if k.startswith("validate_")}
    for name, value in (("duration", args.duration), ("noise_std", args.noise),
                        ("error_bound", args.bound)):
        if value is not None:
            vkw[name] = value
    mode = args.validate or vkw.pop("mode", "none")
    vkw.pop("mode", None)
    if "quantize" in vkw:
        vkw["quantize"] = tuple(vkw["quantize"])
    out = Path(args.out) / f"{spec.name}_stability"
    out.mkdir(parents=True, exist_ok=True)
    load0 = Path("/proc/loadavg").read_text().split()[:3] if Path("/proc/loadavg").exists() else []
    print(f"== {args.spec}: {spec.n_variants} variants x {len(spec.controllers)} controllers "
          f"-> {out}")
    df, timing = stability_map(spec, scfg, chunk_size=args.chunk_size, progress=True)
    t_map = time.perf_counter() - t_start
    df.to_parquet(out / "stability.parquet")
    df.to_csv(out / "stability.csv", index=False)
    print(map_summary(df))
    print(f"   map: {t_map:.1f} s wall (compile {timing['compile_s']:.1f} s, run "
          f"{timing['run_s']:.1f} s, eigenvalues {timing['eig_s']:.2f} s), load average "
          f"{' '.join(load0)}")
    summary = dict(spec=str(args.spec), n_variants=spec.n_variants,
                   controllers=list(spec.controllers), map_seconds=t_map, **timing,
                   loadavg_start=load0, x64=bool(jax.config.jax_enable_x64),
                   stability=dataclasses.asdict(scfg))
    observed = None
    if mode != "none":
        vcfg = ValidationConfig(mode=mode, **vkw)
        observed, seconds = validate(spec, scfg, vcfg, chunk_size=args.chunk_size, progress=True)
        observed.to_parquet(out / "validation.parquet")
        key = ["variant", "controller"]
        merged = observed.merge(df[key + ["rho", "predicted_unstable"]], on=key)
        tables = [agreement_table(merged, "unstable_observed"),
                  agreement_table(merged, "diverged")]
        agree = pd.concat(tables, ignore_index=True)
        agree.to_csv(out / "agreement.csv", index=False)
        text = _markdown(agree)
        (out / "agreement.md").write_text(text + "\n")
        print(f"   validation ({vcfg.mode}, {seconds:.1f} s):")
        print(text)
        summary.update(validation=dataclasses.asdict(vcfg), validation_seconds=seconds,
                       agreement=agree.to_dict(orient="records"))
    for p in plot_map(df, out, observed):
        print(f"   wrote {p}")
    summary["loadavg_end"] = Path("/proc/loadavg").read_text().split()[:3] if load0 else []
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
    return 0


if __name__ == "__main__":
    import argparse
    import sys

    sys.exit(main_stability(add_stability_arguments(argparse.ArgumentParser(
        prog="python -m jaxmpc.stability", description=__doc__)).parse_args()))
