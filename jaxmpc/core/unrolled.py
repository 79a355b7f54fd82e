"""Fixed-size vector, quaternion and Cholesky maths on tuples of scalars.

Why: under `vmap`, XLA:CPU runs arrays with a tiny minor dimension (3, 4,
6) as short inner loops and a small `dot` as one GEMM per matrix. Writing the
same maths on tuples of scalars (each a (batch,) array once vmapped) makes
every operation one long elementwise loop over the batch, and XLA fuses the
whole evaluation (design notes: an unrolled cable-plant evaluation ran 1.0e7
evaluations/s at batch 2,048 on a 2-core CPU, about 10x the array version).

Conventions: a 3-vector is a tuple (x, y, z) of scalar arrays; a quaternion
(w, x, y, z); a 3x3 matrix a tuple of rows; a symmetric n x n matrix its lower
triangle as a list of rows, `S[i][j]` for j <= i. Every function works in
float32 and float64 and is differentiable.
"""

from __future__ import annotations

import jax.numpy as jnp


def total(terms):
    """Sum of a non-empty sequence, without a leading `0 +`."""
    terms = list(terms)
    out = terms[0]
    for t in terms[1:]:
        out = out + t
    return out


def dot(a, b):
    return total(x * y for x, y in zip(a, b))


def cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def axpy(s, x, y):
    """y + s x, elementwise on tuples."""
    return tuple(yi + s * xi for xi, yi in zip(x, y))


def matvec(A, x):
    """A x for A a tuple of rows."""
    return tuple(dot(row, x) for row in A)


def unpack(x, n: int):
    """A (n,) array (per variant) as a tuple of n scalars."""
    return tuple(x[i] for i in range(n))


def pack(x):
    return jnp.stack(x)


# --------------------------------------------------------------- quaternions


def quat_mul(a, b):
    """Hamilton product a * b, quaternions [w, x, y, z]."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


def quat_exp(phi):
    """Unit quaternion of a rotation vector phi [rad], without trigonometry.

    exp(phi) = exp(phi / 8)^8: the eighth angle's quaternion by its Taylor
    series to t^8 (t = |phi| / 16, its half angle), then three quaternion
    squarings. Error against the exact form (float64): round-off (<= 2e-15)
    for |phi| <= 2 rad, 3e-14 at 3 rad; the kernels rotate by h |omega| per
    substep (about 1e-3 rad) or by a Newton step. Smooth and NaN-free at 0.
    Why: XLA:CPU evaluated sin and cos per element, and the exact form cost
    more than the rest of a plant evaluation.
    """
    t2 = dot(phi, phi) * (1.0 / 256.0)
    c = 1.0 + t2 * (-1.0 / 2 + t2 * (1.0 / 24 + t2 * (-1.0 / 720 + t2 * (1.0 / 40320))))
    # sin(t) / |phi / 8| * (phi / 8) = (1 / 16) (sin(t) / t) phi
    s = (1.0 / 16.0) * (1.0 + t2 * (-1.0 / 6 + t2 * (1.0 / 120 + t2 * (-1.0 / 5040
                                                                      + t2 * (1.0 / 362880)))))
    q = (c,) + tuple(s * x for x in phi)
    for _ in range(3):
        w, v = q[0], q[1:]
        q = (w * w - dot(v, v),) + tuple(2.0 * w * x for x in v)
    return q


def quat_normalize(q):
    """q / |q|. One division per component, on purpose: XLA:CPU materialises
    a multi-use division, so the (cheap) chain that produced q is not re-fused
    into every consumer of the result (a multiplication by 1 / |q| was 3x
    slower per plant evaluation; `optimization_barrier` does not survive to
    the fusion pass on the CPU)."""
    n = jnp.sqrt(dot(q, q))
    return tuple(x / n for x in q)


def rotation(q):
    """Rotation matrix (tuple of rows) of a unit quaternion [w, x, y, z]."""
    w, x, y, z = q
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz, wx, wy, wz = x * y, x * z, y * z, w * x, w * y, w * z
    return ((1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy)),
            (2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx)),
            (2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy)))


# ------------------------------------------------------------------ Cholesky


def cholesky(S):
    """Lower Cholesky factor of a symmetric positive definite matrix.

    Args:
      S: lower triangle, S[i][j] for j <= i.
    Returns:
      L[i][j] (j <= i) with S = L L^T.
    """
    n = len(S)
    L = [[None] * (i + 1) for i in range(n)]
    for j in range(n):
        d2 = S[j][j]
        for k in range(j):
            d2 = d2 - L[j][k] * L[j][k]
        d = jnp.sqrt(d2)
        L[j][j] = d
        for i in range(j + 1, n):
            s = S[i][j]
            for k in range(j):
                s = s - L[i][k] * L[j][k]
            # A division, not a multiplication by 1/d: XLA:CPU ends a fusion at
            # a multi-use division, so each entry is computed once and stored.
            # With multiplications the cheap chain is re-fused (recomputed) into
            # every consumer, which grew exponentially over RK4 stages (x250 slower).
            L[i][j] = s / d
    return L


def cho_solve(L, b):
    """Solves S x = b from L = `cholesky(S)`; b a sequence of n scalars."""
    n = len(L)
    y = [None] * n
    for i in range(n):
        s = b[i]
        for k in range(i):
            s = s - L[i][k] * y[k]
        y[i] = s / L[i][i]
    x = [None] * n
    for i in reversed(range(n)):
        s = y[i]
        for k in range(i + 1, n):
            s = s - L[k][i] * x[k]
        x[i] = s / L[i][i]
    return tuple(x)


def gram(rows):
    """Lower triangle of A^T A for A given as a list of rows (m rows of n)."""
    n = len(rows[0])
    return [[total(r[i] * r[j] for r in rows) for j in range(i + 1)] for i in range(n)]


def symmetric_array(S):
    """A full (n, n) array from a lower triangle."""
    n = len(S)
    return jnp.stack([jnp.stack([S[i][j] if j <= i else S[j][i] for j in range(n)])
                      for i in range(n)])
