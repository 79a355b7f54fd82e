"""The closed loop's one-step map, its Jacobian and its eigenvalues.

One control period, `rollout.loop_step`, is a map x_{k+1} = G(x_k) of the loop
state in local coordinates (`chart`) around an operating point (`points`).
`linearise` differentiates it with `jax.jacfwd`, at the nominal point or at the
fixed point that Newton's method finds; `spectral_radius` reads rho = max |eig|.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from jaxmpc import control
from jaxmpc import rollout as ro
from jaxmpc.core.pytree import all_finite
from jaxmpc.stability import points
from jaxmpc.stability.chart import from_tangent, to_tangent
from jaxmpc.stability.spec import StabilityConfig


def operating_point(cfg: ro.LoopConfig, sc: ro.Scenario, scfg: StabilityConfig,
                    controller: control.Controller | None = None) -> points.OperatingPoint:
    """The nominal operating point of the loop (see `jaxmpc.stability.points`):
    the robot held still at the trajectory's start pose; the pendulum turning at
    `scfg.speed` through angle `scfg.phase`, the current that sustains the speed
    at that angle applied, the reference moving with it."""
    controller = controller or ro.build_controller(cfg, sc)
    return points.get(cfg.plant).point(cfg, sc, controller, scfg.speed_for(cfg), scfg.phase)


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
    """(G, x0, unravel, op): G(x) (m,) -> ((m,), signals) is `rollout.loop_step`
    in local coordinates around the operating point `op` (x = 0 is the nominal
    state at t_k; G's output is measured from the nominal state at t_{k+1}),
    with no sensor noise (key None). `cfg.quantize` should be False."""
    controller = ro.build_controller(cfg, sc)
    plant = ro.plant_functions(cfg)
    op = operating_point(cfg, sc, scfg, controller)
    x0, unravel = ravel_pytree(to_tangent(cfg, op.state, op.state))

    def step(x):
        state = from_tangent(cfg, unravel(x), op.state)
        nxt, sig = ro.loop_step(cfg, sc, plant, controller, state, op.target, None)
        return ravel_pytree(to_tangent(cfg, nxt, op.next_state))[0], sig

    return step, jnp.zeros_like(x0), unravel, op


def _value_and_jacobian(G, method: str):
    """x -> (G(x), dG/dx, signals), by `jax.jacfwd` or by one jvp per column."""
    def jacfwd(x):
        def f(x):
            y, sig = G(x)
            return y, (y, sig)

        J, (y, sig) = jax.jacfwd(f, has_aux=True)(x)
        return y, J, sig

    def columns(x):
        # The same forward-mode columns, one jvp at a time (lax.map): an
        # identical Jacobian that compiles about twice as fast on the robot.
        y, sig = G(x)
        cols = jax.lax.map(lambda v: jax.jvp(lambda z: G(z)[0], (x,), (v,))[1],
                           jnp.eye(x.shape[0], dtype=x.dtype))
        return y, cols.T, sig

    return jacfwd if method == "jacfwd" else columns


def linearise(cfg: ro.LoopConfig, sc: ro.Scenario, scfg: StabilityConfig = StabilityConfig()
              ) -> Linearisation:
    """Jacobian of the closed-loop one-step map (`jax.jacfwd`), at the fixed
    point found by Newton's method or at the nominal point (`scfg.fixed_point`).

    Pure and unbatched: vmap it over scenarios. Eigenvalues: `spectral_radius`.
    """
    if cfg.quantize:
        cfg = cfg.replace(quantize=False)
    G, x0, _, op = one_step_map(cfg, sc, scfg)
    value_and_jac = _value_and_jacobian(G, scfg.jacobian)
    steps = scfg.newton_iterations if scfg.method_for(cfg) == "newton" else 0
    eye = jnp.eye(x0.shape[0], dtype=x0.dtype)

    def body(carry, i):
        # Evaluates G and J at the carried x (traced once), then takes a Newton
        # step; the last pass's step is discarded, so J belongs to the x kept.
        x, best = carry
        y, J, sig = value_and_jac(x)
        res = jnp.max(jnp.abs(y - x))
        ok = all_finite(J) & jnp.isfinite(res) & ((i == 0) | (res <= best[1]))
        best = jax.tree_util.tree_map(lambda a, b: jnp.where(ok, a, b),
                                      (x, res, J, y, sig), best)
        dx = jnp.linalg.solve(best[2] - eye, -(best[3] - best[0]))
        return (best[0] + dx, best), res

    y0, J0, sig0 = jax.eval_shape(value_and_jac, x0)
    zeros = lambda s: jnp.zeros(s.shape, s.dtype)  # noqa: E731
    best0 = (x0, jnp.asarray(jnp.inf, x0.dtype), zeros(J0), zeros(y0),
             jax.tree_util.tree_map(zeros, sig0))
    (_, (x, _, J, y, sig)), history = jax.lax.scan(body, (x0, best0), jnp.arange(steps + 1))
    return Linearisation(J, residual=jnp.max(jnp.abs(y - x)), residual0=history[0],
                         offset=jnp.max(jnp.abs(sig["theta"] - op.target.pos)),
                         u_margin=jnp.min(sc.model.current_limit - jnp.abs(sig["u"])))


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
        lam = eigenvalues(flat[ok])
        if drop:
            order = np.argsort(np.abs(lam - 1.0), axis=1)
            lam = np.take_along_axis(lam, order[:, drop:], axis=1)
        idx = np.argmax(np.abs(lam), axis=1)
        dom[ok] = lam[np.arange(lam.shape[0]), idx]
        rho[ok] = np.abs(dom[ok])
    return rho.reshape(batch), dom.reshape(batch)


__all__ = ["Linearisation", "eigenvalues", "linearise", "one_step_map", "operating_point",
           "spectral_radius"]
