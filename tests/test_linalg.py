"""jaxmpc.core.linalg: unrolled Cholesky and normal-equation solves against numpy/jnp."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmpc.core import linalg

# SPD matrices below have cond <= ~1e2; the unrolled Cholesky then loses at most
# ~2 digits to round-off, so 1e-12 relative leaves a >10x margin in float64.
SPD_RTOL = 1e-12
# `solve` squares the condition number (normal equations, cond(A^T A) = cond(A)^2
# <= ~1e3 here), costing ~3 digits: 1e-11 relative.
SOLVE_RTOL = 1e-11
# Gradients are compared with jax.grad of jnp.linalg.solve; the two go through
# different factorisations, so they agree to round-off amplified by cond^2.
GRAD_RTOL = 1e-10
# matmul/matvec: a k-term float64 sum in a different order than numpy's BLAS:
# a few ulps of the terms' magnitude (O(1) here).
MATMUL_TOL = 1e-14
# float32 solve: eps 6e-8 times cond(A^T A) <= 900, plus the rounding of A itself.
F32_RTOL = 3e-4

SIZES = [1, 2, 3, 4, 5, 6]
RHS = [None, 3]  # None: b of shape (n,); m: b of shape (n, m)
# Reverse-mode compile time of the unrolled factorisation grows steeply with n
# (~4.5 CPU-s for one n = 6 case against ~0.3 s at n = 1), so gradients are checked
# at fewer (n, m) cases, always including the robot's n = 6.
GRAD_CASES = [(1, None), (3, None), (3, 2), (6, None)]
BATCH = 4  # random matrices per size, vmapped: one compile checks all of them
# XLA:CPU's LLVM optimisation level 0 roughly halves the compile time of the
# unrolled factorisation's gradient and leaves the arithmetic alone (no fast-math).
FAST_COMPILE = {"xla_backend_optimization_level": 0}


def _spd(rng, n):
    """Random SPD matrix with eigenvalues in [1, 50] (cond <= 50)."""
    Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    return (Q * rng.uniform(1.0, 50.0, size=n)) @ Q.T


def _well_conditioned(rng, n):
    """Random nonsymmetric matrix with singular values in [1, 30]."""
    U, _ = np.linalg.qr(rng.normal(size=(n, n)))
    V, _ = np.linalg.qr(rng.normal(size=(n, n)))
    return (U * rng.uniform(1.0, 30.0, size=n)) @ V.T


def _rhs(rng, n, m, batch=()):
    return rng.normal(size=batch + ((n,) if m is None else (n, m)))


def _np_solve(A, b):
    """numpy.linalg.solve for a batch of matrices and (n,) or (n, m) right-hand sides."""
    return np.stack([np.linalg.solve(a, x) for a, x in zip(A, b)])


@pytest.mark.parametrize("m", RHS)
@pytest.mark.parametrize("n", SIZES)
def test_solvers_match_numpy(n, m):
    rng = np.random.default_rng(100 * n + (m or 0))
    M = np.stack([_spd(rng, n) for _ in range(BATCH)])
    A = np.stack([_well_conditioned(rng, n) for _ in range(BATCH)])
    b = _rhs(rng, n, m, (BATCH,))
    both = jax.jit(jax.vmap(lambda M, A, b: (linalg.cho_solve(M, b), linalg.solve(A, b))),
                   compiler_options=FAST_COMPILE)
    x_cho, x_solve = both(jnp.asarray(M), jnp.asarray(A), jnp.asarray(b))
    assert x_cho.shape == b.shape and x_solve.shape == b.shape
    assert x_cho.dtype == jnp.float64 and x_solve.dtype == jnp.float64
    np.testing.assert_allclose(x_cho, _np_solve(M, b), rtol=SPD_RTOL, atol=SPD_RTOL)
    np.testing.assert_allclose(x_solve, _np_solve(A, b), rtol=SOLVE_RTOL, atol=SOLVE_RTOL)


def test_cholesky_factor_reconstructs():
    rng = np.random.default_rng(7)
    M = _spd(rng, 6)
    factor = jax.jit(lambda M: jnp.stack([jnp.stack([L_ij if L_ij is not None else 0.0 * M[0, 0]
                                                     for L_ij in row])
                                          for row in linalg.cholesky_factor(M)]))
    np.testing.assert_allclose(factor(jnp.asarray(M)), np.linalg.cholesky(M), rtol=SPD_RTOL,
                               atol=SPD_RTOL)


@pytest.mark.parametrize("n,m", GRAD_CASES)
def test_gradients_match_jnp(n, m):
    """jax.grad through cho_solve and solve equals jax.grad through jnp.linalg.solve.

    cho_solve reads only the lower triangle of M (cholesky_factor uses M[i, j]
    for i >= j), so its raw gradient w.r.t. M lives on the lower triangle while
    jnp.linalg.solve's is spread over both; for a symmetric argument they define
    the same function, so the gradient is taken through a symmetric
    parametrisation M = S + S^T + 2n I. `solve` is exact for any A, so its
    gradient w.r.t. the full A must match.
    """
    rng = np.random.default_rng(300 * n + (m or 0))
    S = jnp.asarray(rng.normal(size=(n, n)))
    A = jnp.asarray(_well_conditioned(rng, n))
    b = jnp.asarray(_rhs(rng, n, m))
    w = jnp.asarray(_rhs(rng, n, m))  # a random linear functional of x
    shift = 2.0 * n * jnp.eye(n)

    def loss(solver, M, b):
        x = solver(M, b)
        return jnp.sum(w * x) + 0.5 * jnp.sum(x**2)

    def grads(cho, gen, S, A, b):
        return (jax.grad(lambda S, b: loss(cho, S + S.T + shift, b), argnums=(0, 1))(S, b),
                jax.grad(lambda A, b: loss(gen, A, b), argnums=(0, 1))(A, b))

    got = jax.jit(lambda S, A, b: grads(linalg.cho_solve, linalg.solve, S, A, b),
                  compiler_options=FAST_COMPILE)(S, A, b)
    ref = jax.jit(lambda S, A, b: grads(jnp.linalg.solve, jnp.linalg.solve, S, A, b))(S, A, b)
    for g, r in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(ref)):
        assert np.all(np.isfinite(g))
        np.testing.assert_allclose(g, r, rtol=GRAD_RTOL,
                                   atol=GRAD_RTOL * float(jnp.max(jnp.abs(r))))


@pytest.mark.parametrize("shapes", [((1, 1), (1, 1)), ((3, 2), (2, 4)), ((6, 6), (6, 6)),
                                    ((6, 3), (3, 6))])
def test_matmul_matvec_match_numpy(shapes):
    rng = np.random.default_rng(sum(shapes[0]) + 10 * sum(shapes[1]))
    A, B = rng.normal(size=(BATCH,) + shapes[0]), rng.normal(size=(BATCH,) + shapes[1])
    x = rng.normal(size=(BATCH, shapes[0][1]))
    mm, mv = jax.jit(jax.vmap(lambda A, B, x: (linalg.matmul(A, B), linalg.matvec(A, x))))(
        jnp.asarray(A), jnp.asarray(B), jnp.asarray(x))
    assert mm.shape == (BATCH, shapes[0][0], shapes[1][1]) and mv.shape == (BATCH, shapes[0][0])
    np.testing.assert_allclose(mm, A @ B, rtol=MATMUL_TOL, atol=MATMUL_TOL)
    np.testing.assert_allclose(mv, np.einsum("bij,bj->bi", A, x), rtol=MATMUL_TOL, atol=MATMUL_TOL)


def test_float32_dtype_preserved():
    """The float32 default: results stay float32 and are accurate to float32 round-off."""
    rng = np.random.default_rng(9)
    A = np.stack([_well_conditioned(rng, 6) for _ in range(BATCH)])
    b = rng.normal(size=(BATCH, 6))
    x32 = jax.jit(jax.vmap(linalg.solve))(jnp.asarray(A, jnp.float32), jnp.asarray(b, jnp.float32))
    assert x32.dtype == jnp.float32
    np.testing.assert_allclose(x32, _np_solve(A, b), rtol=F32_RTOL, atol=F32_RTOL)
