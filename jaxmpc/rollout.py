"""One unbatched closed loop, `lax.scan` over the control periods.

Per step k (time t_k = k T_s):
  1. the plant's true joints at t_k go through the encoder (noise, quantisation,
     backward-difference velocity);
  2. for the robot, forward kinematics warm-started from the last estimate;
  3. the model terms (M, h_N) at the estimate (skipped for the PID);
  4. the controller, then the current limit;
  5. the plant advances to t_{k+1} under torque K_tau_plant u.
Metrics compare the true state at t_k with the reference at t_k.

`rollout(cfg, scenario)` is pure: `cfg` (LoopConfig) is static and hashable,
`scenario` (Scenario) is a pytree, so a sweep is `jax.vmap(partial(rollout, cfg))`
over a Scenario with a leading axis. A run that produces a non-finite state or
an error past `cfg.error_bound` is frozen at its last finite state, flagged
`diverged`, and its metrics cover the steps before that (NaN-free).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from jaxmpc import control, pid, references, sensors
from jaxmpc.core.pytree import all_finite
from jaxmpc.plants import registry
from jaxmpc.plants.cable_robot import CLOSED_LOOP_FK_ITERATIONS
from jaxmpc.plants.base import Plant, step_and_tensions

PLANTS = registry.PLANTS
BACKENDS = registry.BACKENDS
CONTROLLERS = ("mpc", "pid")


@dataclass(frozen=True)
class LoopConfig:
    """Static settings of a closed loop (hashable; changing one recompiles).

    Attributes:
      plant: "pendulum" or "cable_robot".
      task: "velocity" or "position".
      controller: "mpc" (closed form, or general when Hc is set) or "pid".
      duration: simulated time [s].
      Ts: control period [s].
      backend: "jax" (hand-written plant), "mjx" (MuJoCo MJX), "pallas" (the
        robot's hand-written plant, its step one fused GPU kernel under vmap) or
        "cpu_kernel" (the same step as one C++ kernel on the CPU).
      disturbance, reference, predictor, Hc: see `control.mpc_controller`.
      hp_max: longest horizon any variant may use (reference preview and the
        general solver's masking) [steps].
      derivative, anti_windup: see `jaxmpc.pid`.
      quantize: quantise the encoders.
      sensor_noise: draw the encoders' Gaussian noise (sc.sensor.noise_std) each
        period. False skips the per-step PRNG split and draw (about 5 % of a robot
        period) and reads noise-free encoders; the spec-driven commands set it from
        their variants (`VariantSpec.has_noise`), and the batch builders refuse a
        noisy variant set under False.
      fk_iterations: Newton iterations of the robot's forward kinematics per period
        (default `cable_robot.CLOSED_LOOP_FK_ITERATIONS`, where the choice is measured).
      error_bound: |tracking error| past which a run counts as diverged
        [rad or rad/s, by task]; None = 1 rad (2 cm of cable on the robot) for
        position, 50 rad/s for velocity.
      settle_band: |error| band for the settling time [rad or rad/s];
        None = 0.02 rad for position, 0.5 rad/s for velocity.
      fk_tolerance: FK residual above which a run is flagged [rad].
      traces: also return per-step traces.
      checkpoint: wrap the scan body in `jax.checkpoint` (recomputed in the
        backward pass), so a gradient stores only the carry per step.
    """

    plant: str = "cable_robot"
    task: str = "position"
    controller: str = "mpc"
    duration: float = 1.5
    Ts: float = 2e-3
    backend: str = "jax"
    disturbance: str = "prediction"
    reference: str = "linear"
    predictor: str = "published"
    Hc: int | None = None
    hp_max: int = 64
    derivative: str = "measurement"
    anti_windup: str = "clamp"
    quantize: bool = True
    sensor_noise: bool = True
    fk_iterations: int = CLOSED_LOOP_FK_ITERATIONS
    error_bound: float | None = None
    settle_band: float | None = None
    fk_tolerance: float = 1e-3
    traces: bool = False
    checkpoint: bool = False

    def __post_init__(self):
        for name, allowed in (("plant", PLANTS), ("backend", BACKENDS), ("controller", CONTROLLERS),
                              ("task", control.TASKS), ("disturbance", control.DISTURBANCE_MODES),
                              ("reference", control.REFERENCE_MODES)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name}: got {getattr(self, name)!r}; expected one of {allowed}")
        registry.check_backend(self.plant, self.backend)
        pid.check_modes(self.derivative, self.anti_windup)
        for name in ("duration", "Ts", "error_bound", "settle_band", "fk_tolerance"):
            value = getattr(self, name)
            if value is not None and not value > 0:
                raise ValueError(f"{name}: got {getattr(self, name)!r}; expected a number > 0")
        if self.Hc is not None and not 1 <= self.Hc <= self.hp_max:
            raise ValueError(f"Hc: got {self.Hc}; expected an integer in [1, hp_max={self.hp_max}]")
        if self.hp_max < 1:
            raise ValueError(f"hp_max: got {self.hp_max}; expected an integer >= 1")

    @property
    def bound(self) -> float:
        """The divergence bound in use [rad or rad/s]."""
        if self.error_bound is not None:
            return self.error_bound
        return 50.0 if self.task == "velocity" else 1.0

    @property
    def band(self) -> float:
        """The settling band in use [rad or rad/s]."""
        if self.settle_band is not None:
            return self.settle_band
        return 0.5 if self.task == "velocity" else 0.02

    @property
    def n_steps(self) -> int:
        return int(round(self.duration / self.Ts))

    @property
    def kind(self) -> registry.PlantKind:
        """The plant's registry entry."""
        return registry.get(self.plant)

    @property
    def n_joints(self) -> int:
        return self.kind.n_joints

    def replace(self, **changes) -> "LoopConfig":
        return dataclasses.replace(self, **changes)


class SensorParams(NamedTuple):
    """Attributes: counts_per_rev: encoder resolution [counts/rev];
    noise_std: Gaussian angle noise before quantisation [rad]."""

    counts_per_rev: jax.Array
    noise_std: jax.Array


class Scenario(NamedTuple):
    """Everything that varies between variants (a pytree; vmap over a leading axis).

    Attributes:
      plant: the truth's parameters (PendulumParams or CableRobotParams).
      model: the controller's belief, same type as `plant`.
      reference: cable_robot.Trajectory or pendulum.PendulumExperiment.
      mpc: control.MPCParams (used when cfg.controller == "mpc").
      pid: pid.PIDGains (used when cfg.controller == "pid").
      sensor: SensorParams.
      key: PRNG key for the sensor noise (unused under cfg.sensor_noise = False).
    """

    plant: Any
    model: Any
    reference: Any
    mpc: control.MPCParams
    pid: pid.PIDGains
    sensor: SensorParams
    key: jax.Array


class Traces(NamedTuple):
    """Per-step traces (T = n_steps): t (T,) [s]; y, ref (T, n) the tracked
    signal and its reference; q_meas (T, n); u (T, n) [A]; tension (T, 6) [N]."""

    t: jax.Array
    y: jax.Array
    ref: jax.Array
    q_meas: jax.Array
    u: jax.Array
    tension: jax.Array


class Metrics(NamedTuple):
    """Closed-loop metrics of one run (n = joints).

    Attributes:
      rms_error, max_error: (n,) of the tracked signal [rad or rad/s].
      sse: () summed squared error over joints and steps (the paper's tuning criterion).
      overshoot: (n,) beyond the final reference, in the direction of the move,
        after the reference stops.
      settling_time: () after the reference stops, until every joint stays in
        `settle_band` [s] (the remaining run time when it never settles).
      rms_current, rms_du: (n,) [A].
      min_tension: () [N] (+inf for the pendulum).
      max_fk_residual: () [rad] (0 for the pendulum or the PID).
      diverged: () bool.
      traces: Traces or None.
    """

    rms_error: jax.Array
    max_error: jax.Array
    sse: jax.Array
    overshoot: jax.Array
    settling_time: jax.Array
    rms_current: jax.Array
    rms_du: jax.Array
    min_tension: jax.Array
    max_fk_residual: jax.Array
    diverged: jax.Array
    traces: Traces | None = None


# ------------------------------------------------------------------ helpers


def plant_functions(cfg: LoopConfig) -> Plant:
    """The plant contract for `cfg.backend` and `cfg.plant`."""
    return registry.dynamics(cfg.plant, cfg.backend)


def joint_reference(cfg: LoopConfig, model: Any, reference: Any) -> references.JointReference:
    """Reference samples for k = 0 .. n_steps + hp_max (so the MPC can look ahead)."""
    return cfg.kind.joint_reference(model, reference, cfg.n_steps + cfg.hp_max + 1, cfg.Ts)


def move_end_time(cfg: LoopConfig, reference: Any) -> jax.Array:
    """When the reference stops changing [s]."""
    return cfg.kind.move_end_time(reference)


def holding_current(cfg: LoopConfig, p: Any, reference: Any) -> jax.Array:
    """The current (n,) [A] that holds the plant `p` still at the start."""
    return cfg.kind.holding_current(p, reference)


def build_controller(cfg: LoopConfig, scenario: Scenario) -> control.Controller:
    """The controller of `cfg`, with hyper-parameters from `scenario`."""
    model = scenario.model
    n = cfg.n_joints
    K_tau = model.torque_constant * jnp.ones(n, model.mass.dtype)
    if cfg.controller == "pid":
        return control.pid_controller(cfg.task, scenario.pid, model.current_limit, cfg.Ts,
                                      derivative=cfg.derivative, anti_windup=cfg.anti_windup)
    return control.mpc_controller(cfg.task, scenario.mpc, K_tau, model.current_limit, cfg.Ts,
                                  disturbance=cfg.disturbance, reference=cfg.reference,
                                  predictor=cfg.predictor, Hc=cfg.Hc)


class LoopState(NamedTuple):
    """Everything the closed loop carries from one control period to the next.

    Attributes:
      plant: the plant's state; encoder: sensors.EncoderState; ctrl: the
      controller's state; pose: the robot's FK warm start (position, quat): the
      last estimate advanced by its twist over Ts, or () for the pendulum;
      u_prev: (n,) the last current [A].
    """

    plant: Any
    encoder: sensors.EncoderState
    ctrl: Any
    pose: Any
    u_prev: jax.Array


class _Carry(NamedTuple):
    loop: LoopState
    key: jax.Array
    alive: jax.Array


def initial_loop_state(cfg: LoopConfig, sc: Scenario, plant: Plant,
                       controller: control.Controller) -> LoopState:
    """The loop at rest at the start, the plant held by its true holding current;
    every controller starts in its steady holding state from the same reading."""
    dtype = sc.model.mass.dtype
    state0 = plant.initial_state(sc.plant, sc.reference)
    pose0 = cfg.kind.initial_pose(sc.reference, dtype)
    u_hold = holding_current(cfg, sc.plant, sc.reference) * jnp.ones(cfg.n_joints, dtype)
    theta0, _ = plant.joints(sc.plant, state0)
    reading0 = sensors.read(theta0, sc.sensor.counts_per_rev, quantized=cfg.quantize)
    n = cfg.n_joints
    # `init` reads only the measured joints (at rest), not the model terms.
    obs0 = control.Observation(reading0, jnp.zeros(n, dtype), jnp.zeros((n, n), dtype),
                               jnp.zeros(n, dtype))
    return LoopState(state0, sensors.init(reading0), controller.init(obs0, u_hold), pose0, u_hold)


def loop_step(cfg: LoopConfig, sc: Scenario, plant: Plant, controller: control.Controller,
              state: LoopState, target: control.Target, key: jax.Array | None):
    """One control period: sensors, FK and model terms, controller, current
    limit, plant. Pure; used by `rollout` and by the stability analysis.

    Args:
      target: the reference around t_k; key: sensor-noise key (None: no noise).
    Returns:
      (the next LoopState, a dict of this step's signals).
    """
    dtype = sc.model.mass.dtype
    n = cfg.n_joints
    theta, theta_dot = plant.joints(sc.plant, state.plant)
    reading = sensors.read(theta, sc.sensor.counts_per_rev, sc.sensor.noise_std, key,
                           quantized=cfg.quantize)
    q_m, qd_m, encoder = sensors.measure(state.encoder, reading, cfg.Ts)
    if controller.needs_model:
        M, h, pose, residual = cfg.kind.model_terms(sc.model, q_m, qd_m, state.pose,
                                                    cfg.fk_iterations, cfg.Ts)
    else:
        M, h = jnp.zeros((n, n), dtype), jnp.zeros(n, dtype)
        pose, residual = state.pose, jnp.zeros((), dtype)
    u, ctrl = controller.update(state.ctrl, control.Observation(q_m, qd_m, M, h), target)
    u = jnp.clip(u, -sc.model.current_limit, sc.model.current_limit)
    torque = sc.plant.torque_constant * u
    new_plant, tension = step_and_tensions(plant, sc.plant, state.plant, torque, cfg.Ts)
    signals = dict(theta=theta, theta_dot=theta_dot, q_meas=q_m, u=u, du=u - state.u_prev,
                   tension=tension, residual=residual)
    return LoopState(new_plant, encoder, ctrl, pose, u), signals


def target_at(cfg: LoopConfig, ref: references.JointReference, k) -> control.Target:
    """The reference around step k: at t_k, and t_{k+1} .. t_{k+hp_max}."""
    return control.Target(ref.pos[k], ref.vel[k],
                          jax.lax.dynamic_slice_in_dim(ref.pos, k + 1, cfg.hp_max),
                          jax.lax.dynamic_slice_in_dim(ref.vel, k + 1, cfg.hp_max))


# ------------------------------------------------------------------ rollout


class _Stats(NamedTuple):
    """Running sums over the steps before a divergence (metrics are computed
    online, so memory does not grow with the run length or the batch)."""

    count: jax.Array
    sum_err2: jax.Array
    max_err: jax.Array
    sum_u2: jax.Array
    sum_du2: jax.Array
    overshoot: jax.Array
    last_outside: jax.Array
    min_tension: jax.Array
    max_residual: jax.Array


def _end_of_move(cfg: LoopConfig, sc: Scenario, ref: references.JointReference):
    """(t_end [s], final reference (n,), direction of the move (n,) in {-1, 0, 1})."""
    t_end = move_end_time(cfg, sc.reference)
    signal = ref.vel if cfg.task == "velocity" else ref.pos
    k_end = jnp.clip(jnp.round(t_end / cfg.Ts).astype(jnp.int32), 1, cfg.n_steps - 1)
    final = signal[k_end]
    direction = jnp.sign(final - signal[k_end - 1] if cfg.task == "velocity" else final - signal[0])
    return t_end, final, direction


def rollout(cfg: LoopConfig, scenario: Scenario) -> Metrics:
    """Runs one closed loop and returns its Metrics (traces when cfg.traces)."""
    sc = scenario
    plant = plant_functions(cfg)
    ref = joint_reference(cfg, sc.model, sc.reference)
    controller = build_controller(cfg, sc)
    velocity = cfg.task == "velocity"
    t_end, final, direction = _end_of_move(cfg, sc, ref)
    dtype = sc.model.mass.dtype
    n = cfg.n_joints

    def body(carry, k):
        c, st = carry
        # Without noise the key is never split: a split and a draw per step cost ~5 %.
        key, sub = jax.random.split(c.key) if cfg.sensor_noise else (c.key, None)
        nxt, sig = loop_step(cfg, sc, plant, controller, c.loop, target_at(cfg, ref, k), sub)
        y = sig["theta_dot"] if velocity else sig["theta"]
        r = ref.vel[k] if velocity else ref.pos[k]
        err = y - r
        ok = all_finite(nxt) & jnp.all(jnp.abs(err) < cfg.bound)
        alive = c.alive & ok
        # A diverged run freezes at its last finite state, so no NaN propagates.
        nxt = jax.tree_util.tree_map(lambda a, b: jnp.where(alive, a, b), nxt, c.loop)
        live = lambda x: jnp.where(alive & jnp.isfinite(x), x, 0.0)  # noqa: E731
        e, u, du = live(err), live(sig["u"]), live(sig["du"])
        t = k * cfg.Ts
        after = alive & (t >= t_end - 1e-9)
        beyond = jnp.where(after, jnp.maximum(live((y - final) * direction), 0.0), 0.0)
        outside = after & jnp.any(jnp.abs(e) > cfg.band)
        st = _Stats(
            st.count + alive, st.sum_err2 + e**2, jnp.maximum(st.max_err, jnp.abs(e)),
            st.sum_u2 + u**2, st.sum_du2 + du**2, jnp.maximum(st.overshoot, beyond),
            jnp.where(outside, t + cfg.Ts, st.last_outside),
            jnp.minimum(st.min_tension, jnp.min(jnp.where(alive, sig["tension"], jnp.inf))),
            jnp.maximum(st.max_residual, jnp.where(alive, sig["residual"], 0.0)))
        trace = None
        if cfg.traces:
            trace = (t, y, r, sig["q_meas"], sig["u"], sig["tension"])
        return (_Carry(nxt, key, alive), st), trace

    zeros = jnp.zeros(n, dtype)
    stats0 = _Stats(jnp.zeros((), jnp.int32), zeros, zeros, zeros, zeros, zeros,
                    jnp.asarray(t_end, dtype), jnp.asarray(jnp.inf, dtype), jnp.zeros((), dtype))
    carry0 = _Carry(initial_loop_state(cfg, sc, plant, controller), sc.key, jnp.array(True))
    # Rematerialise the body in the backward pass: gradient memory O(n_steps x carry).
    step = jax.checkpoint(body) if cfg.checkpoint else body
    (last, stats), trace = jax.lax.scan(step, (carry0, stats0), jnp.arange(cfg.n_steps))
    return _metrics(cfg, t_end, last.alive, stats, None if trace is None else Traces(*trace))


def _metrics(cfg: LoopConfig, t_end, alive, st: _Stats, traces: Traces | None) -> Metrics:
    count = jnp.maximum(st.count, 1)
    rms = lambda total: jnp.sqrt(total / count)  # noqa: E731
    settling = jnp.where(alive, jnp.maximum(st.last_outside - t_end, 0.0), cfg.duration - t_end)
    clean = lambda x: jnp.nan_to_num(x, nan=0.0, posinf=jnp.inf)  # noqa: E731
    return Metrics(
        rms_error=clean(rms(st.sum_err2)),
        max_error=clean(st.max_err),
        sse=clean(jnp.sum(st.sum_err2)),
        overshoot=clean(st.overshoot),
        settling_time=clean(settling),
        rms_current=clean(rms(st.sum_u2)),
        rms_du=clean(rms(st.sum_du2)),
        min_tension=clean(st.min_tension),
        max_fk_residual=clean(st.max_residual),
        diverged=~alive,
        traces=traces,
    )


# ------------------------------------------------------------------ defaults

# Untuned starting gains from a PD/PI pole placement at ~10 Hz on the default
# plants' inertia (robot: M ~ 2e-4 kg m^2, K_tau = 0.0302 N m/A; pendulum:
# J = 6e-3 kg m^2, K_tau = 0.1 N m/A). `jaxmpc.tuning` replaces them.
STARTING_GAINS = {
    ("cable_robot", "position"): (20.0, 200.0, 0.5),
    ("cable_robot", "velocity"): (0.4, 10.0, 0.0),
    ("pendulum", "position"): (8.0, 40.0, 0.3),
    ("pendulum", "velocity"): (4.0, 60.0, 0.0),
}


def default_scenario(
    cfg: LoopConfig,
    *,
    plant: Any = None,
    model: Any = None,
    Hp: float | None = None,
    lam: float | None = None,
    gains: pid.PIDGains | None = None,
    counts_per_rev: float | None = None,
    noise_std: float = 0.0,
    seed: int = 0,
) -> Scenario:
    """A Scenario from the shipped parameter files, with optional overrides.

    Defaults: the plant's default parameters for both truth and model, the
    paper's horizon for the task (pendulum 4; robot 11 velocity / 14 position),
    Q = I and lam = 0 (`lam`: lam * I [1/A^2]), `STARTING_GAINS`, the plant's encoder
    resolution and no noise.
    """
    defaults, reference = cfg.kind.defaults()
    paper_hp = cfg.kind.paper_horizon(reference, cfg.task)
    plant = defaults if plant is None else plant
    model = plant if model is None else model
    dtype = jnp.result_type(float)
    n = cfg.n_joints
    if gains is None:
        kp, ki, kd = STARTING_GAINS[(cfg.plant, cfg.task)]
        full = lambda v: jnp.full(n, v, dtype)  # noqa: E731
        gains = pid.PIDGains(full(kp), full(ki), full(kd), full(0.0), full(0.0))
    counts = plant.encoder_counts_per_rev if counts_per_rev is None else counts_per_rev
    mpc_params = control.MPCParams(
        jnp.asarray(paper_hp if Hp is None else Hp, dtype), jnp.eye(n, dtype=dtype),
        (0.0 if lam is None else lam) * jnp.eye(n, dtype=dtype))
    return Scenario(plant, model, reference, mpc_params, gains,
                    SensorParams(jnp.asarray(counts, dtype), jnp.asarray(noise_std, dtype)),
                    jax.random.PRNGKey(seed))
