"""Constraints every tuned controller must honour (issue 12).

A tuned controller is *feasible* when, on every tuning variant,
  1. the closed loop is linearly stable at its operating point with a margin:
     rho <= 1 - margin, rho the spectral radius of the one-step map's Jacobian
     (`jaxmpc.stability.linearise`: robot held at the start pose, pendulum
     turning at 4 rad/s; velocity tasks leave out their n marginal position
     modes);
  2. every cable stays taut along the whole run: min tension >= floor [N]
     (robot only; the pendulum has no cables);
  3. the run does not diverge (`Metrics.diverged`).

Default margin 0.005. rho is per control period (T_s = 2 ms), so a mode with
rho = 1 - m decays with the time constant T_s / -ln(1 - m) ~ T_s / m: 0.4 s at
m = 0.005. That is the slowest decay this project accepts: a perturbation
(the end of the move, a quantisation step) then falls below 1 % (e^-4.6) in
1.8 s, inside the 2 s of settling the shipped tuning windows now include. The
shipped position PID had rho = 1.0086 (a mode growing 0.86 % per step) and
passed a 2.5 s window unnoticed; a loop with rho just below 1 (say 0.999,
tau = 2 s) would equally pass a short window while ringing for seconds, which
the paper's criterion cannot see. The margin closes both gaps; it is a
setting (`Constraints.rho_margin`), recorded in every gains file.

Default tension floor 0.1 N. The plant models the cables as massless,
inextensible and able to pull only; a cable near 0 N is about to go slack,
where the model stops describing a real robot (sag, elastic snap). 0.1 N is
about 9 % of the static tension at the start pose of the default robot
(1.11 N per cable, `static_tension`) and a fifth of the minimum tension both paper controllers
reach on the paper's move (0.42 N MPC, 0.48 N PID), so it rules out pushing
and slack cables without ruling out the controllers the paper ran.

Held-out draws (`Constraints.holdout`, `tension_margin`). Under a noisy
sensor the minimum tension is a random variable: which way the quantiser
rounds near a count edge changes the current spikes, and with them the
tension dips. A search that holds the floor on its few tuning draws selects
points that are lucky on those draws: the 2026-12-21 position files, searched
at 0.1 N on 4 draws a payload, fell to -0.019 N (PID) and -0.049 N (MPC) on 32
draws they had not seen (docs/issue12.md). So the search holds a larger floor,
`tension_floor + tension_margin`, on its tuning draws (screening, refinement,
local search), and with `holdout` the final check also requires the plain
floor, and no divergence, on the spec's [holdout] variants, which nothing was
searched on. Zero failures in M held-out draws bounds the chance that a draw
breaks the floor below 3/M at 95 % confidence (the rule of three).

The spectral radius is computed inside jit (`rho_of`), so it can be vmapped
over thousands of candidates and used by the tuner's rejection test
(`eigvals`: XLA's kernel on the CPU, NumPy on the host elsewhere). The
screening's large batches take the Jacobians from the graph and their
eigenvalues on the host (`rho_from_jacobians`).
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from jaxmpc import rollout as ro

DEFAULT_RHO_MARGIN = 0.005
DEFAULT_TENSION_FLOOR = 0.1  # N


@dataclass(frozen=True)
class Constraints:
    """Feasibility limits (hashable; static under jit).

    Attributes:
      rho_margin: required stability margin: rho <= 1 - rho_margin.
      tension_floor: minimum cable tension along the run [N] (robot only), on
        every tuning variant and, with `holdout`, every held-out one.
      tension_margin: extra tension [N] the search requires on its tuning
        variants (`tuning_tension_floor`): it absorbs the draw-to-draw spread of
        the minimum tension under sensor noise (0: none).
      holdout: the final check also requires the floor and no divergence on
        the held-out variants (`screening.check`; the Problem's `holdout`).
      allow_divergence: False (default): any diverged tuning variant makes a
        candidate infeasible.
      check_rho: compute rho inside the refinement's rejection test (True), or
        only at the end (False; cheaper compile).
    """

    rho_margin: float = DEFAULT_RHO_MARGIN
    tension_floor: float = DEFAULT_TENSION_FLOOR
    tension_margin: float = 0.0
    holdout: bool = False
    allow_divergence: bool = False
    check_rho: bool = True

    def __post_init__(self):
        if not self.tension_margin >= 0.0:
            raise ValueError(f"constraints.tension_margin: got {self.tension_margin!r}; "
                             "expected a tension >= 0 N")

    @property
    def rho_max(self) -> float:
        return 1.0 - self.rho_margin

    @property
    def tuning_tension_floor(self) -> float:
        """The floor held on the tuning variants [N]: tension_floor + tension_margin."""
        return self.tension_floor + self.tension_margin

    def describe(self) -> dict:
        return dict(rho_max=self.rho_max, rho_margin=self.rho_margin,
                    tension_floor=self.tension_floor, tension_margin=self.tension_margin,
                    holdout=self.holdout, allow_divergence=self.allow_divergence)


def _host_eigvals(J: jax.Array) -> jax.Array:
    """`np.linalg.eigvals` on the host, as an in-graph callback (any leading batch dims)."""
    cdtype = jnp.result_type(J.dtype, jnp.complex64)
    out = jax.ShapeDtypeStruct(J.shape[:-1], cdtype)
    return jax.pure_callback(lambda a: np.linalg.eigvals(a).astype(cdtype), out, J,
                             vmap_method="expand_dims")


def eigvals(J: jax.Array) -> jax.Array:
    """Eigenvalues (..., n) of real square matrices J (..., n, n), jittable and
    vmappable on every backend: XLA's kernel on the CPU (an executable with a
    host callback stays out of the persistent compile cache), NumPy on the host
    through a callback elsewhere (XLA has no eig kernel on a GPU)."""
    return jax.lax.platform_dependent(J, cpu=jnp.linalg.eigvals, default=_host_eigvals)


def drop_for(cfg: ro.LoopConfig) -> int:
    """How many eigenvalues nearest 1 rho leaves out (velocity tasks: the n
    marginal position modes)."""
    from jaxmpc import stability as st

    return st.StabilityConfig().drop_for(cfg)


def jacobian_of(cfg: ro.LoopConfig, sc: ro.Scenario) -> jax.Array:
    """(m, m) Jacobian of one scenario's closed-loop period at its operating point."""
    from jaxmpc import stability as st

    return st.linearise(cfg.replace(traces=False, quantize=False), sc, st.StabilityConfig()).J


def rho_of(cfg: ro.LoopConfig, sc: ro.Scenario, drop: int | None = None) -> jax.Array:
    """Spectral radius () of one scenario's closed loop at its operating point,
    computed in-graph (vmappable, jittable on every backend). Non-finite
    Jacobians give +inf. Velocity tasks drop the n eigenvalues closest to 1."""
    drop = drop_for(cfg) if drop is None else drop
    J = jacobian_of(cfg, sc)
    ok = jnp.all(jnp.isfinite(J))
    lam = eigvals(jnp.where(ok, J, 0.0))
    mag = jnp.abs(lam)
    if drop:
        # Leave out the `drop` eigenvalues nearest 1 (the marginal position modes).
        dist = jnp.abs(lam - 1.0)
        order = jnp.argsort(dist)
        mag = mag[order][drop:]
    return jnp.where(ok, jnp.max(mag), jnp.inf).astype(J.real.dtype)


def rho_from_jacobians(J: np.ndarray, drop: int) -> np.ndarray:
    """(K,) worst rho over the variants of Jacobians J (K, N, m, m), on the host
    (`jaxmpc.stability.spectral_radius`); a non-finite Jacobian gives +inf."""
    from jaxmpc import stability as st

    rho, _ = st.spectral_radius(J, drop=drop)
    return np.max(np.where(np.isfinite(rho), rho, np.inf), axis=-1)


def static_tension(p=None) -> np.ndarray:
    """(6,) cable tensions [N] holding the default robot still at the trajectory's start."""
    from jaxmpc import cable_robot

    p = cable_robot.default_params() if p is None else p
    traj = cable_robot.default_trajectory()
    quat = jnp.array([1.0, 0.0, 0.0, 0.0])
    tau = cable_robot.bias(p, traj.start, quat, jnp.zeros(6))
    return np.asarray(-tau / p.pulley_radius)


def feasible(c: Constraints, rho, min_tension, diverged) -> np.ndarray:
    """Boolean mask: rho (K,), min_tension (K,) and diverged (K,) per candidate
    (worst over the tuning variants) against the limits (the tension against
    `tuning_tension_floor`)."""
    ok = np.asarray(rho) <= c.rho_max
    ok &= np.asarray(min_tension) >= c.tuning_tension_floor
    if not c.allow_divergence:
        ok &= ~np.asarray(diverged, bool)
    return ok


__all__ = ["Constraints", "DEFAULT_RHO_MARGIN", "DEFAULT_TENSION_FLOOR", "drop_for", "eigvals",
           "feasible", "jacobian_of", "rho_from_jacobians", "rho_of", "static_tension"]
