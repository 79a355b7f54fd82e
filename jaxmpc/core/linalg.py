"""Small dense linear algebra written out in plain arithmetic.

For the 1x1 and 6x6 systems of this project, XLA's batched LAPACK-style
kernels are dominated by per-matrix overhead. Unrolling the factorisation at
trace time into scalar `jnp` operations lets XLA fuse the whole solve and
vectorise it across the vmapped batch (about 19x faster than a vmapped
`jnp.linalg.solve` at batch 65,536 on a 2-core CPU, see design notes).
Every function works for any static size n and is differentiable.
"""

from __future__ import annotations

import jax.numpy as jnp


def cholesky_factor(M):
    """Lower Cholesky factor of an SPD matrix, as a nested list of scalars.

    Args:
      M: (n, n) symmetric positive definite.
    Returns:
      L with L[i][j] a scalar array for j <= i, M = L L^T.
    """
    n = M.shape[-1]
    L = [[None] * n for _ in range(n)]
    for j in range(n):
        d = jnp.sqrt(M[j, j] - sum(L[j][k] ** 2 for k in range(j)))
        L[j][j] = d
        for i in range(j + 1, n):
            L[i][j] = (M[i, j] - sum(L[i][k] * L[j][k] for k in range(j))) / d
    return L


def cho_solve(M, b):
    """Solves M x = b for SPD M.

    Args:
      M: (n, n) symmetric positive definite.
      b: (n,) or (n, m).
    Returns:
      x with the shape of b.
    """
    n = M.shape[-1]
    L = cholesky_factor(M)
    y = []
    for i in range(n):
        y.append((b[i] - sum(L[i][k] * y[k] for k in range(i))) / L[i][i])
    x = [None] * n
    for i in reversed(range(n)):
        x[i] = (y[i] - sum(L[k][i] * x[k] for k in range(i + 1, n))) / L[i][i]
    return jnp.stack(x)


def solve(A, b):
    """Solves A x = b for a square, well-conditioned A via the normal equations.

    The cable robot's A has cond(A) <= 15 over the workspace (params notes), so
    cond(A^T A) <= 225: the squared conditioning costs about 2.4 digits, which
    float64 tests and float32 control both absorb.

    Args:
      A: (n, n) nonsingular.
      b: (n,) or (n, m).
    """
    At = A.T
    return cho_solve(matmul(At, A), matmul(At, b) if b.ndim == 2 else matvec(At, b))


def matmul(A, B):
    """A @ B for small matrices, as a sum of outer products over the (static)
    inner dimension.

    Under vmap, XLA:CPU lowers a batched 6x6x6 `dot` to one tiny GEMM per
    matrix; the unrolled sum fuses into one elementwise loop over the batch,
    about 27x faster at batch 65,536 on a 2-core CPU (same results).

    Args:
      A: (m, k); B: (k, n).
    """
    return sum(A[:, j, None] * B[None, j, :] for j in range(A.shape[-1]))


def matvec(A, x):
    """A @ x (m,) for a small (m, k) matrix, unrolled over k (see `matmul`)."""
    return sum(A[:, j] * x[j] for j in range(A.shape[-1]))
