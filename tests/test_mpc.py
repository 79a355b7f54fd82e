"""Checks of jaxmpc.mpc against brute-force numpy references (float64).

Every closed form is compared with the numerical least-squares minimiser of
its cost, built row by row as an affine function of u in numpy and solved
with `numpy.linalg.lstsq`; the general MPC is compared with a dense solve of
the full stacked residual, whose prediction steps the constant-acceleration
recursion sample by sample (independent of `prediction_weights`).
"""

from fractions import Fraction

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmpc import mpc

# Relative agreement (max |du| / max |u|) with a float64 lstsq reference. The
# stacked systems have cond ~ 1e3-1e6 (M^-1 K_tau conditioning times the n^2
# spread of the rows over Hp = 50, and the lambda rows in the general case),
# so the reference itself carries ~cond * 1e-16 of error.
RTOL_LSTSQ = 1e-8
# Two algebraically identical float64 evaluations in a different order (closed
# form vs Cholesky of the normal equations, or preview sums vs P1/P2/P3).
RTOL_SAME = 1e-11
# Central finite differences of a smooth rational function in float64,
# step 1e-5: truncation ~ h^2 * u''' and cancellation ~ eps / h.
RTOL_FD = 1e-6
# float32 law vs float64 law: a few float32 ulps through P1/P2 and M a.
RTOL_F32 = 1e-5

TS_VALUES = (2e-3, 1e-2)
HP_VALUES = (1, 2, 7, 14, 50)

# Jitted once per shape: Hp and Ts are traced, so the parametrized cases reuse
# the compiled code (the eager entry points are exercised by the bad-input tests).
_vel = jax.jit(mpc.velocity_control)
_pos = jax.jit(mpc.position_control, static_argnames=("predictor",))
_vel_preview = jax.jit(mpc.velocity_control_preview)
_pos_preview = jax.jit(mpc.position_control_preview)


def _rel(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300)


def _spd(rng, n, cond=30.0):
    Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    return (Q * np.geomspace(1.0, cond, n)) @ Q.T


def _problem(seed, n):
    """A random model and state in realistic units (cable-robot-like scales)."""
    rng = np.random.default_rng(seed)
    return dict(
        M=3e-4 * _spd(rng, n),
        h_n=0.05 * rng.normal(size=n),
        K_tau=np.diag(rng.uniform(0.02, 0.05, n)),
        q=rng.normal(size=n),
        qd=5.0 * rng.normal(size=n),
        r=rng.normal(size=n),
        dr=0.05 * rng.normal(size=n),
        d=1e-3 * rng.normal(size=n),
        u_prev=rng.normal(size=n),
        rng=rng,
    )


def _sqrt_psd(A):
    w, V = np.linalg.eigh(0.5 * (A + A.T))
    return (V * np.sqrt(np.clip(w, 0, None))) @ V.T


# ------------------------------------------------------ numpy references


def _lstsq_single(p, order, Hp, Ts, r_tilde):
    """argmin_u sum_n |free(n) + c_n M^-1 (K u - h) - (r~(n) - d)|^2 by lstsq.

    order 1: free = qd, c_n = n Ts (cost (17)); order 2: free = q + n qd Ts,
    c_n = n^2 Ts^2 / 2 (cost (28)). r_tilde: (Hp, n).
    """
    Minv = np.linalg.inv(p["M"])
    G, b = Minv @ p["K_tau"], Minv @ p["h_n"]
    rows, rhs = [], []
    for k in range(1, Hp + 1):
        if order == 1:
            free, c = p["qd"], k * Ts
        else:
            free, c = p["q"] + k * p["qd"] * Ts, k * k * Ts * Ts / 2
        rows.append(c * G)
        rhs.append(-(free - c * b - (r_tilde[k - 1] - p["d"])))
    return np.linalg.lstsq(np.vstack(rows), np.concatenate(rhs), rcond=None)[0]


def _lstsq_general(p, order, Hp, Hc, Q, lam, Ts, r_tilde):
    """Dense least squares for the general MPC; returns u_1.

    Prediction by stepping q+ = q + qd Ts + a Ts^2/2, qd+ = qd + a Ts with
    a_j = M^-1 (K u_min(j, Hc) - h), each state kept as an affine map of U.
    """
    n = p["M"].shape[0]
    N = n * Hc
    Minv = np.linalg.inv(p["M"])
    G, b = Minv @ p["K_tau"], Minv @ p["h_n"]
    pos = (np.zeros((n, N)), p["q"].copy())
    vel = (np.zeros((n, N)), p["qd"].copy())
    sQ, sL = _sqrt_psd(Q), _sqrt_psd(lam)
    rows, rhs = [], []
    for j in range(1, Hp + 1):
        m = min(j, Hc) - 1
        acc = (np.zeros((n, N)), -b)
        acc[0][:, m * n:(m + 1) * n] = G
        pos = (pos[0] + vel[0] * Ts + acc[0] * Ts**2 / 2, pos[1] + vel[1] * Ts + acc[1] * Ts**2 / 2)
        vel = (vel[0] + acc[0] * Ts, vel[1] + acc[1] * Ts)
        out = vel if order == 1 else pos
        rows.append(sQ @ out[0])
        rhs.append(-(sQ @ (out[1] - (r_tilde[j - 1] - p["d"]))))
    for m in range(Hc):
        Dm = np.zeros((n, N))
        Dm[:, m * n:(m + 1) * n] = np.eye(n)
        off = np.zeros(n)
        if m == 0:
            off = -p["u_prev"]
        else:
            Dm[:, (m - 1) * n:m * n] = -np.eye(n)
        rows.append(sL @ Dm)
        rhs.append(-(sL @ off))
    U = np.linalg.lstsq(np.vstack(rows), np.concatenate(rhs), rcond=None)[0]
    return U[:n]


def _linear_reference(p, rows, predictor="published"):
    lead = np.arange(rows)[:, None] + (0 if predictor == "published" else 1)
    return p["r"] + lead * p["dr"]


# ------------------------------------------------------------ coefficients


@pytest.mark.parametrize("Hp", list(range(1, 51)))
def test_coefficients_equal_power_sum_ratios(Hp):
    s2 = sum(Fraction(k) ** 2 for k in range(1, Hp + 1))
    s3 = sum(Fraction(k) ** 3 for k in range(1, Hp + 1))
    s4 = sum(Fraction(k) ** 4 for k in range(1, Hp + 1))
    P1, P2, P3 = mpc.coefficients(Hp)
    np.testing.assert_allclose(
        [P1, P2, P3], [float(s4 / s2), float(s3 / s2), float(1 - s3 / s2)], rtol=1e-14, atol=1e-14
    )


def test_coefficients_at_one_and_not_the_appendix_typo():
    np.testing.assert_allclose(mpc.coefficients(1), (1.0, 1.0, 0.0), atol=1e-15)
    # (77) prints 5 / (3Hp^2 + 3Hp + 1): a typo twice over (paper-notes item 1).
    P1, _, _ = mpc.coefficients(14)
    assert abs(P1 - 5 / (3 * 14**2 + 3 * 14 + 1)) > 1.0


def test_coefficients_batched_shape():
    P1, P2, P3 = mpc.coefficients(jnp.arange(1.0, 11.0).reshape(2, 5))
    assert P1.shape == P2.shape == P3.shape == (2, 5)


# ------------------------------------------------------------ closed forms


@pytest.mark.parametrize("n", [1, 6])
@pytest.mark.parametrize("Ts", TS_VALUES)
@pytest.mark.parametrize("Hp", HP_VALUES)
def test_velocity_law_is_lstsq_minimiser(n, Ts, Hp):
    p = _problem(100 * Hp + n, n)
    u = _vel(p["M"], p["h_n"], p["K_tau"], p["qd"], p["r"], p["d"], Hp, Ts)
    ref = _lstsq_single(p, 1, Hp, Ts, np.broadcast_to(p["r"], (Hp, n)))
    assert _rel(u, ref) < RTOL_LSTSQ


@pytest.mark.parametrize("predictor", ["published", "eq20"])
@pytest.mark.parametrize("n", [1, 6])
@pytest.mark.parametrize("Ts", TS_VALUES)
@pytest.mark.parametrize("Hp", HP_VALUES)
def test_position_law_is_lstsq_minimiser(predictor, n, Ts, Hp):
    p = _problem(100 * Hp + n + 7, n)
    u = _pos(p["M"], p["h_n"], p["K_tau"], p["q"], p["qd"], p["r"], p["dr"], p["d"], Hp, Ts,
             predictor=predictor)
    ref = _lstsq_single(p, 2, Hp, Ts, _linear_reference(p, Hp, predictor))
    assert _rel(u, ref) < RTOL_LSTSQ


def test_predictors_differ_by_the_dr_coefficient():
    p = _problem(3, 6)
    args = (p["M"], p["h_n"], p["K_tau"], p["q"], p["qd"], p["r"], p["dr"], p["d"], 14, 2e-3)
    u71 = _pos(*args)
    u20 = _pos(*args, predictor="eq20")
    # (71) with r + dr in place of r is (20): r~(n) = r + n dr.
    shifted = list(args)
    shifted[5] = p["r"] + p["dr"]
    assert _rel(_pos(*shifted), u20) < RTOL_SAME
    assert _rel(u71, u20) > 1e-3


def test_one_step_horizon_lands_on_target():
    """At Hp = 1 the position law puts q_{k+1} on r - d, the velocity law qd_{k+1}."""
    p = _problem(5, 6)
    M, h, K, Ts = p["M"], p["h_n"], p["K_tau"], 2e-3
    u = mpc.position_control(M, h, K, p["q"], p["qd"], p["r"], p["dr"], p["d"], 1, Ts)
    a = np.linalg.solve(M, K @ np.asarray(u) - h)
    np.testing.assert_allclose(p["q"] + p["qd"] * Ts + a * Ts**2 / 2, p["r"] - p["d"], atol=1e-10)
    u = mpc.velocity_control(M, h, K, p["qd"], p["r"], p["d"], 1, Ts)
    a = np.linalg.solve(M, K @ np.asarray(u) - h)
    np.testing.assert_allclose(p["qd"] + a * Ts, p["r"] - p["d"], atol=1e-10)


def test_float32_in_float32_out():
    p = _problem(11, 6)
    f32 = {k: jnp.asarray(v, jnp.float32) for k, v in p.items() if k != "rng"}
    u32 = mpc.position_control(f32["M"], f32["h_n"], f32["K_tau"], f32["q"], f32["qd"], f32["r"],
                               f32["dr"], f32["d"], 14, 2e-3)
    u64 = mpc.position_control(p["M"], p["h_n"], p["K_tau"], p["q"], p["qd"], p["r"], p["dr"],
                               p["d"], 14, 2e-3)
    assert u32.dtype == jnp.float32
    assert _rel(u32, u64) < RTOL_F32


# ----------------------------------------------------------------- preview


@pytest.mark.parametrize("n", [1, 6])
@pytest.mark.parametrize("Hp", [1, 3, 14, 50])
def test_preview_laws_are_lstsq_minimisers(n, Hp):
    p = _problem(7 * Hp + n, n)
    rng, Ts = p["rng"], 2e-3
    M, h, K = p["M"], p["h_n"], p["K_tau"]
    r_pos = np.cumsum(rng.normal(size=(mpc.HP_MAX, n)), axis=0) * 0.1  # nonlinear
    r_vel = rng.normal(size=(mpc.HP_MAX, n))
    u = _pos_preview(M, h, K, p["q"], p["qd"], r_pos, p["d"], Hp, Ts)
    assert _rel(u, _lstsq_single(p, 2, Hp, Ts, r_pos)) < RTOL_LSTSQ
    u = _vel_preview(M, h, K, p["qd"], r_vel, p["d"], Hp, Ts)
    assert _rel(u, _lstsq_single(p, 1, Hp, Ts, r_vel)) < RTOL_LSTSQ
    # the keyword on the closed forms dispatches to the preview laws
    if Hp == 14:  # the keyword on the closed forms dispatches to the preview laws
        u2 = mpc.velocity_control(M, h, K, p["qd"], None, p["d"], Hp, Ts, r_future=r_vel)
        assert _rel(u2, u) < RTOL_SAME


@pytest.mark.parametrize("predictor", ["published", "eq20"])
def test_preview_reduces_to_closed_forms_on_linear_reference(predictor):
    for Hp in (1, 2, 14, 50):
        p = _problem(Hp, 6)
        M, h, K, Ts = p["M"], p["h_n"], p["K_tau"], 2e-3
        r_lin = _linear_reference(p, mpc.HP_MAX, predictor)
        u_prev = _pos_preview(M, h, K, p["q"], p["qd"], r_lin, p["d"], Hp, Ts)
        u_cf = _pos(M, h, K, p["q"], p["qd"], p["r"], p["dr"], p["d"], Hp, Ts,
                    predictor=predictor)
        assert _rel(u_prev, u_cf) < RTOL_SAME
        r_const = np.broadcast_to(p["r"], (mpc.HP_MAX, 6))
        u_prev = _vel_preview(M, h, K, p["qd"], r_const, p["d"], Hp, Ts)
        u_cf = _vel(M, h, K, p["qd"], p["r"], p["d"], Hp, Ts)
        assert _rel(u_prev, u_cf) < RTOL_SAME
    u_kw = mpc.position_control(M, h, K, p["q"], p["qd"], None, None, p["d"], Hp, Ts,
                                r_future=r_lin)
    assert _rel(u_kw, _pos(M, h, K, p["q"], p["qd"], p["r"], p["dr"], p["d"], Hp, Ts,
                           predictor=predictor)) < RTOL_SAME


# ---------------------------------------------------------- general solver

_general_pos = jax.jit(mpc.general_position_control, static_argnames=("Hc", "predictor", "solver"))
_general_vel = jax.jit(mpc.general_velocity_control, static_argnames=("Hc", "solver"))


def _general(order, p, Hp, Hc, Q, lam, Ts, **kw):
    M, h, K = p["M"], p["h_n"], p["K_tau"]
    if order == 1:
        return _general_vel(M, h, K, p["qd"], p["r"], p["d"], p["u_prev"], Hp, Hc, Q, lam, Ts,
                            **kw)
    return _general_pos(M, h, K, p["q"], p["qd"], p["r"], p["dr"], p["d"], p["u_prev"], Hp, Hc,
                        Q, lam, Ts, **kw)


@pytest.mark.parametrize("n", [1, 6])
def test_general_equals_closed_forms_at_hc1_lam0(n):
    """Holds for any SPD Q, not just Q = I: with lam = 0 and a fully actuated
    model the optimum zeroes the gradient for each joint separately."""
    zero = np.zeros((n, n))
    for Hp in (1, 5, 14, 50):
        p = _problem(Hp + 31 * n, n)
        M, h, K, Ts = p["M"], p["h_n"], p["K_tau"], 2e-3
        u_vel = _vel(M, h, K, p["qd"], p["r"], p["d"], Hp, Ts)
        u_pos = _pos(M, h, K, p["q"], p["qd"], p["r"], p["dr"], p["d"], Hp, Ts)
        for Q in (np.eye(n), _spd(p["rng"], n, cond=100.0)):
            assert _rel(_general(1, p, Hp, 1, Q, zero, Ts), u_vel) < RTOL_SAME
            assert _rel(_general(2, p, Hp, 1, Q, zero, Ts), u_pos) < RTOL_SAME
        u20 = _pos(M, h, K, p["q"], p["qd"], p["r"], p["dr"], p["d"], Hp, Ts, predictor="eq20")
        assert _rel(_general(2, p, Hp, 1, np.eye(n), zero, Ts, predictor="eq20"), u20) < RTOL_SAME


@pytest.mark.parametrize("n,Hc,Hp", [(6, 1, 14), (1, 3, 14)])
def test_block_solver_equals_lapack(n, Hc, Hp):
    p = _problem(Hc, n)
    lam = 0.3 * _lam_scale(p, 2, 2e-3) * np.eye(n)
    u_l = _general(2, p, Hp, Hc, np.eye(n), lam, 2e-3)
    u_b = _general(2, p, Hp, Hc, np.eye(n), lam, 2e-3, solver="block")
    assert _rel(u_b, u_l) < RTOL_SAME


def _lam_scale(p, order, Ts):
    """A lambda [1/A^2] at which the input-rate term competes with tracking."""
    B = np.linalg.solve(p["K_tau"], p["M"]) / Ts**order
    return 1.0 / np.linalg.norm(B, 2) ** 2


# (n, Hc, Hp): Hp = Hc is the smallest valid horizon; each (n, Hc) compiles once.
GENERAL_CASES = [(6, 2, 2), (6, 2, 9), (6, 5, 5), (6, 5, 40), (1, 3, 14), (1, 3, 50)]


@pytest.mark.parametrize("order", [1, 2])
@pytest.mark.parametrize("n,Hc,Hp", GENERAL_CASES)
def test_general_equals_dense_lstsq(order, n, Hc, Hp):
    p = _problem(1000 * Hc + Hp + 10 * n + order, n)
    rng, Ts = p["rng"], 2e-3
    Q = _spd(rng, n, cond=10.0)
    lam = 0.3 * _lam_scale(p, order, Ts) * _spd(rng, n, cond=10.0)
    u = _general(order, p, Hp, Hc, Q, lam, Ts)
    r_t = np.broadcast_to(p["r"], (Hp, n)) if order == 1 else _linear_reference(p, Hp)
    ref = _lstsq_general(p, order, Hp, Hc, Q, lam, Ts, r_t)
    assert _rel(u, ref) < RTOL_LSTSQ
    # not vacuous: lambda moves the answer
    u0 = _general(order, p, Hp, Hc, Q, np.zeros((n, n)), Ts)
    assert _rel(u, u0) > 1e-3


@pytest.mark.parametrize("order", [1, 2])
def test_general_lam0_independent_of_q(order):
    p = _problem(77, 6)
    zero = np.zeros((6, 6))
    u_eye = _general(order, p, 20, 5, np.eye(6), zero, 2e-3)
    u_q = _general(order, p, 20, 5, _spd(p["rng"], 6, cond=1e3), zero, 2e-3)
    assert _rel(u_q, u_eye) < 1e-9  # Cholesky of a cond-1e3 Q changes rounding only


def test_general_position_preview_equals_dense_lstsq():
    p = _problem(9, 6)
    rng, Ts, Hp, Hc = p["rng"], 2e-3, 20, 2
    r_future = p["r"] + np.cumsum(rng.normal(size=(mpc.HP_MAX, 6)), axis=0) * 0.01
    Q, lam = np.eye(6), 0.3 * _lam_scale(p, 2, Ts) * np.eye(6)
    u = _general(2, p, Hp, Hc, Q, lam, Ts, r_future=r_future)
    ref = _lstsq_general(p, 2, Hp, Hc, Q, lam, Ts, r_future)
    assert _rel(u, ref) < RTOL_LSTSQ


def test_general_u_max_clips():
    p = _problem(13, 6)
    u = _general(2, p, 14, 2, np.eye(6), np.zeros((6, 6)), 2e-3)
    bound = 0.5 * float(np.max(np.abs(u)))
    uc = _general(2, p, 14, 2, np.eye(6), np.zeros((6, 6)), 2e-3, u_max=bound)
    np.testing.assert_allclose(uc, np.clip(u, -bound, bound), rtol=1e-15)


def test_prediction_weights_match_stepping():
    """W of `prediction_weights` against summing the causal kernel directly."""
    for Hc in (1, 2, 5):
        Wv, Wp = mpc.prediction_weights(1, Hc, 12), mpc.prediction_weights(2, Hc, 12)
        for k in range(1, 13):
            for m in range(1, Hc + 1):
                js = [j for j in range(1, k + 1) if min(j, Hc) == m]
                assert Wv[k - 1, m - 1] == len(js)
                assert Wp[k - 1, m - 1] == sum(k - j + 0.5 for j in js)


# ------------------------------------------------------- gradients, batching


def test_position_law_gradient_wrt_real_horizon():
    p = _problem(21, 6)
    w = p["rng"].normal(size=6)
    args = {k: p[k] for k in ("M", "h_n", "K_tau", "q", "qd", "r", "dr", "d")}

    def f(Hp):
        return jnp.dot(w, mpc.position_control(**args, Hp=Hp, Ts=2e-3))

    grad = jax.jit(jax.grad(f))
    for Hp in (1.5, 3.7, 14.0, 30.2):
        g = grad(Hp)
        fd = (f(Hp + 1e-5) - f(Hp - 1e-5)) / 2e-5
        np.testing.assert_allclose(g, fd, rtol=RTOL_FD)


def test_velocity_law_gradient_wrt_real_horizon():
    p = _problem(22, 6)
    w = p["rng"].normal(size=6)

    def f(Hp):
        return jnp.dot(w, mpc.velocity_control(p["M"], p["h_n"], p["K_tau"], p["qd"], p["r"],
                                               p["d"], Hp, 2e-3))

    g = jax.grad(f)(4.5)
    np.testing.assert_allclose(g, (f(4.5 + 1e-5) - f(4.5 - 1e-5)) / 2e-5, rtol=RTOL_FD)


# One compiled batched general solver (Hc = 2, vmapped over Hp), shared by tests.
_HC_BATCHED = 2
_general_over_hp = jax.jit(jax.vmap(
    lambda M, h, K, q, qd, r, dr, d, up, hp, Q, lam, Ts: mpc.general_position_control(
        M, h, K, q, qd, r, dr, d, up, hp, _HC_BATCHED, Q, lam, Ts),
    in_axes=(None,) * 9 + (0, None, None, None)))


def _general_hp_batch(p, Hps, Q, lam, Ts):
    keys = ("M", "h_n", "K_tau", "q", "qd", "r", "dr", "d", "u_prev")
    return _general_over_hp(*(p[k] for k in keys), Hps, Q, lam, Ts)


def test_jit_vmap_over_horizons_equals_per_item():
    p = _problem(23, 6)
    M, h, K, Ts = p["M"], p["h_n"], p["K_tau"], 2e-3
    Hps = jnp.array([2.0, 3.5, 14.0, 50.0])

    closed = jax.jit(jax.vmap(lambda hp: mpc.position_control(
        M, h, K, p["q"], p["qd"], p["r"], p["dr"], p["d"], hp, Ts)))(Hps)
    lam = 0.3 * _lam_scale(p, 2, Ts) * np.eye(6)
    general = _general_hp_batch(p, Hps, np.eye(6), lam, Ts)
    r_future = _linear_reference(p, mpc.HP_MAX)
    preview = jax.jit(jax.vmap(lambda hp: mpc.position_control_preview(
        M, h, K, p["q"], p["qd"], r_future, p["d"], hp, Ts)))(Hps)
    for i, hp in enumerate(np.asarray(Hps)):
        one = _pos(M, h, K, p["q"], p["qd"], p["r"], p["dr"], p["d"], hp, Ts)
        assert _rel(closed[i], one) < RTOL_SAME
        # the masked laws act with floor(Hp)
        g1 = _general(2, p, np.floor(hp), _HC_BATCHED, np.eye(6), lam, Ts)
        assert _rel(general[i], g1) < RTOL_SAME
        pv = _pos_preview(M, h, K, p["q"], p["qd"], r_future, p["d"], np.floor(hp), Ts)
        assert _rel(preview[i], pv) < RTOL_SAME


def test_vmap_over_states_equals_per_item():
    probs = [_problem(s, 6) for s in range(4)]
    stack = {k: np.stack([q[k] for q in probs]) for k in ("M", "h_n", "K_tau", "q", "qd", "r",
                                                          "dr", "d")}
    out = jax.jit(jax.vmap(lambda M, h, K, q, qd, r, dr, d: mpc.position_control(
        M, h, K, q, qd, r, dr, d, 14, 2e-3)))(*stack.values())
    for i, q in enumerate(probs):
        one = _pos(q["M"], q["h_n"], q["K_tau"], q["q"], q["qd"], q["r"], q["dr"], q["d"], 14,
                   2e-3)
        assert _rel(out[i], one) < RTOL_SAME


# -------------------------------------------------------------- bad inputs


def _pos_args(p, **over):
    a = dict(M=p["M"], h_n=p["h_n"], K_tau=p["K_tau"], q=p["q"], qd=p["qd"], r=p["r"],
             dr=p["dr"], d=p["d"], Hp=14, Ts=2e-3)
    a.update(over)
    return a


def _gen_args(p, **over):
    a = _pos_args(p, u_prev=p["u_prev"], Hc=3, Q=np.eye(6), lam=np.zeros((6, 6)))
    a.update(over)
    return a


@pytest.mark.parametrize("Hp", [0, 0.5, -3, np.nan])
def test_bad_prediction_horizon(Hp):
    p = _problem(0, 6)
    with pytest.raises(ValueError, match=r"Hp: .*\[1, inf\)"):
        mpc.position_control(**_pos_args(p, Hp=Hp))
    with pytest.raises(ValueError, match=r"Hp: .*\[1, inf\)"):
        mpc.velocity_control(p["M"], p["h_n"], p["K_tau"], p["qd"], p["r"], p["d"], Hp, 2e-3)
    with pytest.raises(ValueError, match=r"Hp: .*\[1, 64\]"):
        mpc.general_position_control(**_gen_args(p, Hp=Hp, Hc=1))


def test_bad_horizons_of_general_solver():
    p = _problem(0, 6)
    with pytest.raises(ValueError, match=r"Hp: .*\[1, 64\].*Hp_max=64"):
        mpc.general_position_control(**_gen_args(p, Hp=65))
    with pytest.raises(ValueError, match=r"Hc: got 0; expected a control horizon >= 1"):
        mpc.general_position_control(**_gen_args(p, Hc=0))
    with pytest.raises(ValueError, match=r"Hc: got 15; expected 1 <= Hc <= Hp"):
        mpc.general_position_control(**_gen_args(p, Hc=15))
    with pytest.raises(ValueError, match=r"Hc: .*static Python int"):
        mpc.general_position_control(**_gen_args(p, Hc=2.5))
    with pytest.raises(ValueError, match=r"Hp_max"):
        mpc.general_position_control(**_gen_args(p, Hp_max=0))
    with pytest.raises(ValueError, match=r"Q: .*positive definite"):
        mpc.general_position_control(**_gen_args(p, Q=np.zeros((6, 6))))
    with pytest.raises(ValueError, match=r"r_future: got shape"):
        mpc.position_control_preview(p["M"], p["h_n"], p["K_tau"], p["q"], p["qd"],
                                     np.zeros((64, 5)), p["d"], 14, 2e-3)
    with pytest.raises(ValueError, match=r"Hp: .*\[1, 10\]"):
        mpc.position_control_preview(p["M"], p["h_n"], p["K_tau"], p["q"], p["qd"],
                                     np.zeros((10, 6)), p["d"], 14, 2e-3)
    with pytest.raises(ValueError, match=r"predictor"):
        mpc.position_control(**_pos_args(p), predictor="eq71")


@pytest.mark.parametrize("Ts", [0.0, -2e-3, np.inf])
def test_bad_sampling_period(Ts):
    p = _problem(0, 6)
    with pytest.raises(ValueError, match=r"Ts: .*\(0, inf\) s"):
        mpc.position_control(**_pos_args(p, Ts=Ts))
    with pytest.raises(ValueError, match=r"Ts: "):
        mpc.general_position_control(**_gen_args(p, Ts=Ts))


def test_bad_torque_constant():
    p = _problem(0, 6)
    K = p["K_tau"].copy()
    K[2, 2] = 0.0
    with pytest.raises(ValueError, match=r"K_tau: singular"):
        mpc.position_control(**_pos_args(p, K_tau=K))
    with pytest.raises(ValueError, match=r"K_tau: singular"):
        mpc.velocity_control(p["M"], p["h_n"], K, p["qd"], p["r"], p["d"], 14, 2e-3)
    K = p["K_tau"].copy()
    K[0, 1] = 1e-3
    with pytest.raises(ValueError, match=r"K_tau: has off-diagonal"):
        mpc.position_control(**_pos_args(p, K_tau=K))
    with pytest.raises(ValueError, match=r"K_tau: got shape"):
        mpc.position_control(**_pos_args(p, K_tau=np.ones(6)))


def test_traced_invalid_horizon_is_finite_and_flagged():
    p = _problem(0, 6)
    Hps = jnp.array([0.0, 1.0, 14.0, 80.0])
    u = _general_hp_batch(p, Hps, np.eye(6), np.zeros((6, 6)), 2e-3)
    assert np.all(np.isfinite(u))
    np.testing.assert_array_equal(mpc.horizon_is_valid(Hps, Hc=_HC_BATCHED, Hp_max=64),
                                  [False, False, True, False])
    g = jax.jit(jax.vmap(lambda hp: mpc.position_control(**_pos_args(p, Hp=hp))))
    assert np.all(np.isfinite(g(Hps)))


def test_check_functions_accept_batched_values():
    mpc.check_horizon(np.arange(1, 65), Hp_max=64)
    with pytest.raises(ValueError, match="Hp: got 0"):
        mpc.check_horizon(np.arange(0, 10))
    mpc.check_torque_constant(np.stack([np.eye(6) * 0.03] * 3))
    with pytest.raises(ValueError, match="Hc"):
        mpc.check_control_horizon(4, np.array([5, 3]))


# ------------------------------------------- every horizon 1..50, vectorised

HP_ALL = np.arange(1, 51)


def _stacked_problems(n, seed0):
    """One random problem per H_p in HP_ALL, stacked along a leading axis."""
    probs = [_problem(seed0 + int(Hp), n) for Hp in HP_ALL]
    keys = ("M", "h_n", "K_tau", "q", "qd", "r", "dr", "d")
    return probs, {k: np.stack([p[k] for p in probs]) for k in keys}


@pytest.mark.parametrize("n", [1, 6])
@pytest.mark.parametrize("Ts", TS_VALUES)
def test_closed_form_laws_are_lstsq_minimisers_for_every_horizon(n, Ts):
    """Laws (19), (30) (both predictors) and both preview laws equal the numpy
    least-squares minimiser of their cost at every H_p in 1..50 (one vmapped
    call per law over the 50 horizons, each with its own random problem)."""
    probs, S = _stacked_problems(n, 5000 + 10 * n)
    hps = jnp.asarray(HP_ALL, jnp.float64)
    u_vel = jax.vmap(lambda s, hp: mpc.velocity_control(
        s["M"], s["h_n"], s["K_tau"], s["qd"], s["r"], s["d"], hp, Ts))(S, hps)
    u_pos = {pred: jax.vmap(lambda s, hp, pred=pred: mpc.position_control(
        s["M"], s["h_n"], s["K_tau"], s["q"], s["qd"], s["r"], s["dr"], s["d"], hp, Ts,
        predictor=pred))(S, hps) for pred in ("published", "eq20")}
    rng = np.random.default_rng(77 + n)
    r_pos = np.cumsum(rng.normal(size=(len(HP_ALL), mpc.HP_MAX, n)), axis=1) * 0.1
    r_vel = rng.normal(size=(len(HP_ALL), mpc.HP_MAX, n))
    u_pos_pre = jax.vmap(lambda s, r, hp: mpc.position_control_preview(
        s["M"], s["h_n"], s["K_tau"], s["q"], s["qd"], r, s["d"], hp, Ts))(S, r_pos, hps)
    u_vel_pre = jax.vmap(lambda s, r, hp: mpc.velocity_control_preview(
        s["M"], s["h_n"], s["K_tau"], s["qd"], r, s["d"], hp, Ts))(S, r_vel, hps)
    for i, Hp in enumerate(HP_ALL):
        p = probs[i]
        ref = _lstsq_single(p, 1, int(Hp), Ts, np.broadcast_to(p["r"], (Hp, n)))
        assert _rel(u_vel[i], ref) < RTOL_LSTSQ, ("velocity", Hp)
        for pred, u in u_pos.items():
            ref = _lstsq_single(p, 2, int(Hp), Ts, _linear_reference(p, int(Hp), pred))
            assert _rel(u[i], ref) < RTOL_LSTSQ, (pred, Hp)
        ref = _lstsq_single(p, 2, int(Hp), Ts, r_pos[i])
        assert _rel(u_pos_pre[i], ref) < RTOL_LSTSQ, ("position preview", Hp)
        ref = _lstsq_single(p, 1, int(Hp), Ts, r_vel[i])
        assert _rel(u_vel_pre[i], ref) < RTOL_LSTSQ, ("velocity preview", Hp)


@pytest.mark.parametrize("name", ["q", "qd", "r", "dr", "d"])
def test_position_law_refuses_a_vector_of_another_joint_count_than_M(name):
    """A state vector must have M's n entries (checked before the law, by name), even
    when every state vector agrees with the others."""
    p = _problem(0, 6)
    short = {k: np.asarray(p[k])[:5] for k in ("q", "qd", "r", "dr", "d")}
    with pytest.raises(ValueError, match=rf"{name}: got shape \(5,\); expected \(6,\)"):
        mpc.position_control(**_pos_args(p, **{name: short[name]}))
    with pytest.raises(ValueError, match=r"q: got shape \(5,\); expected \(6,\)"):
        mpc.position_control(**_pos_args(p, **short))


def test_position_law_returns_the_law_and_its_acceleration_under_the_same_checks():
    """`position_law` is `position_control`'s u with the acceleration a it asks of the
    model (M a = K_tau u - h_N); the controller's `prediction="law"` path reads both
    from it, so it gets the same shape checks."""
    p = _problem(0, 6)
    args = _pos_args(p)
    u, a = mpc.position_law(**args)
    np.testing.assert_array_equal(u, mpc.position_control(**args))
    np.testing.assert_allclose(args["M"] @ a, args["K_tau"] @ u - args["h_n"], rtol=1e-12,
                               atol=1e-12)  # float64, one 6x6 product: round-off
    with pytest.raises(ValueError, match=r"q: got shape \(5,\); expected \(6,\)"):
        mpc.position_law(**_pos_args(p, q=np.asarray(p["q"])[:5]))
