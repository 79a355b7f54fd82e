"""The general (H_c, lambda) MPC: a Cholesky solve of the normal equations with the
causal prediction (paper-notes item 5)."""

from __future__ import annotations

from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy import linalg as jsl

from jaxmpc.core import linalg
from jaxmpc.mpc.checks import (HP_MAX, SOLVERS, Predictor, check_control_horizon, check_horizon,
                               check_max_horizon, check_model, check_predictor, check_r_future,
                               check_sampling_period, check_vector_shapes, check_weights)
from jaxmpc.mpc.common import clip_current, currents, float_dtype, horizon_mask


# ------------------------------------------------------- general formulation


def prediction_weights(order: int, Hc: int, Hp_max: int) -> np.ndarray:
    """Causal prediction weights W (Hp_max, Hc) of the general MPC (static numpy).

    With x_m = a_m T_s^order the scaled acceleration of input u_m (u_j = u_Hc
    for j >= Hc), the forced response n samples ahead is sum_m W[n-1, m-1] x_m:
      order 1 (velocity): sum_{j<=n} a_j T_s, so W[n, m] = [m <= n] for m < Hc
        and W[n, Hc] = max(n - Hc + 1, 0);
      order 2 (position): sum_{j<=n} (n - j + 1/2) a_j T_s^2, so
        W[n, m] = (n - m + 1/2) [m <= n] for m < Hc and
        W[n, Hc] = max(n - Hc + 1, 0)^2 / 2.
    With Hc = 1: W[n] = n (velocity) and n^2 / 2 (position).
    """
    n = np.arange(1, Hp_max + 1, dtype=np.float64)[:, None]
    m = np.arange(1, Hc + 1, dtype=np.float64)[None, :]
    tail = np.maximum(n - Hc + 1, 0.0)
    if order == 1:
        W = (m <= n).astype(np.float64)
        W[:, -1:] = tail
    elif order == 2:
        W = np.where(m <= n, n - m + 0.5, 0.0)
        W[:, -1:] = tail * tail / 2
    else:
        raise ValueError(f"order: got {order!r}; expected 1 (velocity) or 2 (position)")
    return W


def _difference_gram(Hc: int) -> np.ndarray:
    """D^T D (Hc, Hc) for D the first difference (Delta u_1 = u_1 - u_prev, ...)."""
    D = np.eye(Hc) - np.eye(Hc, k=-1)
    return D.T @ D


def _first_block_solve(H, g, n: int, Hc: int):
    """x_1 (n,) of H x = g for SPD H (n Hc, n Hc), by block elimination.

    Eliminates the blocks Hc, Hc-1, ..., 2 onto the first one (symmetric block
    Gaussian elimination: each pivot block is an SPD Schur complement) and
    solves only for x_1, so there is no back substitution. Every pivot solve
    is an unrolled n x n Cholesky (`jaxmpc.core.linalg.cho_solve`) with a matrix
    right-hand side, which XLA fuses and vectorises under vmap.
    """
    for j in reversed(range(1, Hc)):
        lo, hi = j * n, (j + 1) * n
        rhs = jnp.concatenate([H[lo:hi, :lo], g[lo:hi, None]], axis=1)  # (n, j n + 1)
        X = linalg.cho_solve(H[lo:hi, lo:hi], rhs)
        coupling = H[:lo, lo:hi]  # (j n, n)
        H = H[:lo, :lo] - coupling @ X[:, :lo]
        g = g[:lo] - coupling @ X[:, lo]
    return linalg.cho_solve(H, g)


def _spd_solve_first(H, g, n: int, Hc: int, solver: str):
    """First block x_1 (n,) of the solution of H x = g, H SPD (n Hc, n Hc).

    The system is Jacobi-scaled first (unit diagonal), which removes the scale
    difference between the tracking and the input-rate terms.
    """
    s = 1 / jnp.sqrt(jnp.diagonal(H))
    Hs = H * s[:, None] * s[None, :]
    if solver == "block":
        y = _first_block_solve(Hs, g * s, n, Hc)
    else:
        y = jsl.cho_solve(jsl.cho_factor(Hs, lower=True), g * s)[:n]
    return y * s[:n]


def _general(M, h_n, K_tau, c, u_prev, mask, Hc, Q, lam, Ts, order, solver):
    """Shared solver: c (Hp_max, n) free-response error, mask (Hp_max,)."""
    n = M.shape[0]
    dtype = c.dtype
    W = jnp.asarray(prediction_weights(order, Hc, c.shape[0]), dtype) * mask[:, None]
    Q = 0.5 * (Q + Q.T)
    lam = 0.5 * (lam + lam.T)
    k = jnp.diagonal(K_tau)
    B = M / (k[:, None] * Ts**order)  # u_m = K^-1 h + B x_m [A per rad or rad/s]
    R = B.T @ lam @ B
    H = jnp.kron(W.T @ W, Q) + jnp.kron(jnp.asarray(_difference_gram(Hc), dtype), R)
    g = -((W.T @ c) @ Q.T)  # (Hc, n)
    g = g.at[0].add(-(B.T @ (lam @ (h_n / k - u_prev))))
    x1 = _spd_solve_first(H, g.reshape(Hc * n), n, Hc, solver)
    return currents(M, h_n, K_tau, x1 / Ts**order)


def _general_common(M, h_n, K_tau, u_prev, Hp, Hc, Q, lam, Ts, Hp_max, r_future, solver):
    if solver not in SOLVERS:
        raise ValueError(f"solver: got {solver!r}; expected one of {SOLVERS}")
    n = check_model(M, h_n, K_tau)
    check_vector_shapes(n, u_prev=u_prev)
    if jnp.shape(Q) != (n, n) or jnp.shape(lam) != (n, n):
        raise ValueError(
            f"Q, lam: got shapes {jnp.shape(Q)}, {jnp.shape(lam)}; expected ({n}, {n}) each "
            "(use w * jnp.eye(n) for a scalar weight)"
        )
    check_weights(Q, lam)
    if r_future is not None:
        Hp_max = jnp.shape(r_future)[0] if Hp_max is None else Hp_max
    Hp_max = check_max_horizon(HP_MAX if Hp_max is None else Hp_max)
    check_horizon(Hp, Hp_max=Hp_max)
    Hc = check_control_horizon(Hc, Hp)
    if Hc > Hp_max:
        raise ValueError(f"Hc: got {Hc}; expected 1 <= Hc <= Hp_max = {Hp_max}")
    check_sampling_period(Ts)
    if r_future is not None:
        check_r_future(r_future, n, Hp, Hp_max)
    return n, Hc, Hp_max


def general_velocity_control(
    M, h_n, K_tau, qd, r, d, u_prev, Hp, Hc: int, Q, lam, Ts, *,
    Hp_max: int | None = None, u_max=None, r_future=None,
    solver: Literal["lapack", "block"] = "lapack",
) -> jax.Array:
    """General predictive velocity control (10)-(16), causal prediction.

    Decision variables u_1..u_Hc (u_j = u_Hc for j >= Hc), accelerations
    a_j = M^-1 (K_tau u_j - h_N) (model frozen over the horizon), prediction
    qd_{k+n} = qd + sum_{j<=n} a_j T_s (paper-notes item 5), and cost
        J = sum_{n=1}^{H_p} e_n^T Q e_n + sum_{m=1}^{H_c} du_m^T lam du_m,
        e_n = qd_{k+n} - (r~(n) - d),  du_1 = u_1 - u_prev, du_m = u_m - u_{m-1},
    with r~(n) = r (eq. (3)) or the preview r_future[n - 1].

    The unknowns are the scaled accelerations x_m = a_m T_s, so that
    u_m = K_tau^-1 (h_N + M x_m / T_s) and M is never inverted; the
    (n Hc, n Hc) normal equations
        [(W^T W) (x) Q + (D^T D) (x) B^T lam B] x = -(W^T (x) Q) c - e_1 (x) B^T lam (K^-1 h_N - u_prev)
    (W = `prediction_weights`, masked to n <= H_p; B = K_tau^-1 M / T_s; D the
    first difference) are Jacobi-scaled (unit diagonal) and solved by a
    Cholesky factorisation; no iterative optimiser. Returns u_1.

    With lam = 0 the answer does not depend on Q (any SPD Q), and with also
    H_c = 1 it is eq. (19) exactly (to rounding).

    Args:
      M, h_n, K_tau, qd, r, d: as in `velocity_control`.
      u_prev: (n,) input applied at the previous step [A].
      Hp: prediction horizon [samples], may be traced; masked up to the static
        `Hp_max`. A real H_p acts as floor(H_p). 1 <= Hc <= H_p <= Hp_max.
      Hc: control horizon (static Python int).
      Q: (n, n) SPD output weight [1/(rad/s)^2]; lam: (n, n) symmetric PSD input
        rate weight [1/A^2].
      Ts: sampling period [s].
      Hp_max: static maximum horizon (default `HP_MAX` = 64, or r_future's rows).
      u_max: optional current bound [A] (scalar or (n,)): the output is clipped
        to [-u_max, u_max]. Clipping is NOT the constrained optimum.
      r_future: optional (Hp_max, n) future velocity reference [rad/s]; then `r`
        is ignored.
      solver: "lapack" (default: one jax.scipy cho_factor of the whole
        system; compiles in ~2 s) or "block" (block elimination onto u_1 with
        unrolled n x n Cholesky pivots from `jaxmpc.core.linalg`; about 2x faster
        per instance under a large vmap at Hc = 1, no faster at Hc = 3, and its
        compile time grows quickly with Hc: ~8 s at n = 6, Hc = 3).
    Returns:
      u_1: (n,) motor currents [A].
    """
    n, Hc, Hp_max = _general_common(M, h_n, K_tau, u_prev, Hp, Hc, Q, lam, Ts, Hp_max, r_future,
                                    solver)
    check_vector_shapes(n, qd=qd, d=d, r=None if r_future is not None else r)
    dtype = float_dtype(M, h_n, qd, d, u_prev, Q, lam, r if r_future is None else r_future)
    _, mask = horizon_mask(Hp, Hp_max, dtype, lo=Hc)
    target = (jnp.broadcast_to(r, (Hp_max, n)) if r_future is None else r_future) - d
    c = jnp.asarray(qd - target, dtype)
    u = _general(M, h_n, K_tau, c, u_prev, mask, Hc, Q, lam, Ts, 1, solver)
    return clip_current(u, u_max)


def general_position_control(
    M, h_n, K_tau, q, qd, r, dr, d, u_prev, Hp, Hc: int, Q, lam, Ts, *,
    Hp_max: int | None = None, u_max=None, r_future=None, predictor: Predictor = "published",
    solver: Literal["lapack", "block"] = "lapack",
) -> jax.Array:
    """General predictive position control (23)-(27), causal prediction.

    As `general_velocity_control`, with the position prediction
        q_{k+n} = q + n qd T_s + sum_{j<=n} (n - j + 1/2) a_j T_s^2
    (the exact integral of a piecewise-constant acceleration; all a_j equal
    gives (n^2/2) a T_s^2), cost
        J = sum_{n=1}^{H_p} e_n^T Q e_n + sum_{m=1}^{H_c} du_m^T lam du_m,
        e_n = q_{k+n} - (r~(n) - d),
    r~(n) = r + (n - 1) dr (published (71)), r + n dr (`predictor="eq20"`) or
    the preview r_future[n - 1]. Unknowns x_m = a_m T_s^2 [rad],
    B = K_tau^-1 M / T_s^2. With lam = 0 the answer does not depend on Q, and
    with also H_c = 1 it is eq. (30) exactly (to rounding).

    Args:
      M, h_n, K_tau, q, qd, r, dr, d: as in `position_control`.
      u_prev: (n,) input applied at the previous step [A].
      Hp, Hc, Ts, Hp_max, u_max, solver: as in `general_velocity_control`.
      Q: (n, n) SPD output weight [1/rad^2]; lam: (n, n) symmetric PSD [1/A^2].
      r_future: optional (Hp_max, n) future position reference [rad]; then r,
        dr and `predictor` are ignored.
      predictor: "published" or "eq20" (static).
    Returns:
      u_1: (n,) motor currents [A].
    """
    check_predictor(predictor)
    n, Hc, Hp_max = _general_common(M, h_n, K_tau, u_prev, Hp, Hc, Q, lam, Ts, Hp_max, r_future,
                                    solver)
    vecs = dict(q=q, qd=qd, d=d)
    if r_future is None:
        vecs.update(r=r, dr=dr)
    check_vector_shapes(n, **vecs)
    dtype = float_dtype(M, h_n, q, qd, d, u_prev, Q, lam,
                         *((r, dr) if r_future is None else (r_future,)))
    steps, mask = horizon_mask(Hp, Hp_max, dtype, lo=Hc)
    if r_future is None:
        lead = steps - 1 if predictor == "published" else steps
        r_future = r + lead[:, None] * dr
    c = jnp.asarray(q + steps[:, None] * (qd * Ts) - (r_future - d), dtype)
    u = _general(M, h_n, K_tau, c, u_prev, mask, Hc, Q, lam, Ts, 2, solver)
    return clip_current(u, u_max)
