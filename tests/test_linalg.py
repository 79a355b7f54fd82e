"""jaxmpc.linalg: unrolled Cholesky and normal-equation solves against numpy/jnp."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmpc import linalg

# SPD matrices below have cond <= ~1e2; the unrolled Cholesky then loses at most
# ~2 digits to round-off, so 1e-12 relative leaves a >10x margin in float64.
SPD_RTOL = 1e-12
# `solve` squares the condition number (normal equations, cond(A^T A) = cond(A)^2
# <= ~1e3 here), costing ~3 digits: 1e-11 relative.
SOLVE_RTOL = 1e-11
# Gradients are compared with jax.grad of jnp.linalg.solve; the two go through
# different factorisations, so they agree to round-off amplified by cond^2.
GRAD_RTOL = 1e-10

SIZES = [1, 2, 3, 4, 5, 6]
RHS = [None, 1, 3]  # None: b of shape (n,); m: b of shape (n, m)


def _spd(rng, n):
    """Random SPD matrix with eigenvalues in [1, 50] (cond <= 50)."""
    Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    return (Q * rng.uniform(1.0, 50.0, size=n)) @ Q.T


def _well_conditioned(rng, n):
    """Random nonsymmetric matrix with singular values in [1, 30]."""
    U, _ = np.linalg.qr(rng.normal(size=(n, n)))
    V, _ = np.linalg.qr(rng.normal(size=(n, n)))
    return (U * rng.uniform(1.0, 30.0, size=n)) @ V.T


def _rhs(rng, n, m):
    return rng.normal(size=(n,) if m is None else (n, m))


@pytest.mark.parametrize("m", RHS)
@pytest.mark.parametrize("n", SIZES)
def test_cho_solve_matches_numpy(n, m):
    rng = np.random.default_rng(100 * n + (m or 0))
    f = jax.jit(linalg.cho_solve)
    for _ in range(3):
        M, b = _spd(rng, n), _rhs(rng, n, m)
        x = f(jnp.asarray(M), jnp.asarray(b))
        assert x.shape == b.shape and x.dtype == jnp.float64
        np.testing.assert_allclose(x, np.linalg.solve(M, b), rtol=SPD_RTOL, atol=SPD_RTOL)


@pytest.mark.parametrize("m", RHS)
@pytest.mark.parametrize("n", SIZES)
def test_solve_matches_numpy(n, m):
    rng = np.random.default_rng(200 * n + (m or 0))
    f = jax.jit(linalg.solve)
    for _ in range(3):
        A, b = _well_conditioned(rng, n), _rhs(rng, n, m)
        x = f(jnp.asarray(A), jnp.asarray(b))
        assert x.shape == b.shape
        np.testing.assert_allclose(x, np.linalg.solve(A, b), rtol=SOLVE_RTOL, atol=SOLVE_RTOL)


def test_cholesky_factor_reconstructs():
    rng = np.random.default_rng(7)
    M = _spd(rng, 6)
    L = linalg.cholesky_factor(jnp.asarray(M))
    Lm = np.array([[float(L[i][j]) if j <= i else 0.0 for j in range(6)] for i in range(6)])
    np.testing.assert_allclose(Lm, np.linalg.cholesky(M), rtol=SPD_RTOL, atol=SPD_RTOL)


@pytest.mark.parametrize("m", [None, 2])
@pytest.mark.parametrize("n", SIZES)
def test_cho_solve_gradient_matches_jnp(n, m):
    """Gradient w.r.t. a symmetric parametrisation M = S + S^T + shift and b.

    cho_solve reads only the lower triangle of M (cholesky_factor uses M[i, j]
    for i >= j), so its raw gradient w.r.t. M lives on the lower triangle while
    jnp.linalg.solve's is spread over both; for a symmetric argument they define
    the same function, so gradients through a symmetric parametrisation agree.
    """
    rng = np.random.default_rng(300 * n + (m or 0))
    S = jnp.asarray(rng.normal(size=(n, n)))
    b = jnp.asarray(_rhs(rng, n, m))
    w = jnp.asarray(_rhs(rng, n, m))  # a random linear functional of x
    shift = 2.0 * n * jnp.eye(n)

    def loss(solver, S, b):
        M = S + S.T + shift
        x = solver(M, b)
        return jnp.sum(w * x) + 0.5 * jnp.sum(x**2)

    g = jax.jit(jax.grad(lambda S, b: loss(linalg.cho_solve, S, b), argnums=(0, 1)))(S, b)
    ref = jax.grad(lambda S, b: loss(jnp.linalg.solve, S, b), argnums=(0, 1))(S, b)
    for a, r in zip(g, ref):
        np.testing.assert_allclose(a, r, rtol=GRAD_RTOL, atol=GRAD_RTOL * float(jnp.max(jnp.abs(r))))


@pytest.mark.parametrize("m", [None, 2])
@pytest.mark.parametrize("n", SIZES)
def test_solve_gradient_matches_jnp(n, m):
    rng = np.random.default_rng(400 * n + (m or 0))
    A = jnp.asarray(_well_conditioned(rng, n))
    b = jnp.asarray(_rhs(rng, n, m))
    w = jnp.asarray(_rhs(rng, n, m))

    def loss(solver, A, b):
        x = solver(A, b)
        return jnp.sum(w * x) + 0.5 * jnp.sum(x**2)

    g = jax.jit(jax.grad(lambda A, b: loss(linalg.solve, A, b), argnums=(0, 1)))(A, b)
    ref = jax.grad(lambda A, b: loss(jnp.linalg.solve, A, b), argnums=(0, 1))(A, b)
    for a, r in zip(g, ref):
        np.testing.assert_allclose(a, r, rtol=GRAD_RTOL, atol=GRAD_RTOL * float(jnp.max(jnp.abs(r))))


def test_vmap_and_float32():
    """Batched use (the reason the solve is unrolled) and the float32 default dtype."""
    rng = np.random.default_rng(9)
    Ms = np.stack([_spd(rng, 6) for _ in range(8)])
    bs = rng.normal(size=(8, 6))
    x = jax.jit(jax.vmap(linalg.cho_solve))(jnp.asarray(Ms), jnp.asarray(bs))
    np.testing.assert_allclose(x, np.linalg.solve(Ms, bs[..., None])[..., 0], rtol=SPD_RTOL,
                               atol=SPD_RTOL)
    x32 = jax.vmap(linalg.solve)(jnp.asarray(Ms, jnp.float32), jnp.asarray(bs, jnp.float32))
    assert x32.dtype == jnp.float32
    # float32: eps 6e-8 times cond(A^T A) <= 2500 -> ~1e-4 relative.
    np.testing.assert_allclose(x32, np.linalg.solve(Ms, bs[..., None])[..., 0], rtol=3e-4,
                               atol=3e-4)
