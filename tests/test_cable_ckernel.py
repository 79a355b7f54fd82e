"""The robot's plant step as one C++ kernel (backend "cpu_kernel") equals the XLA step
(float64), batched or not, per-variant parameters or shared, with and without the
tensions; derivatives go through XLA; a closed loop on "cpu_kernel" equals one on "jax";
the generator prints a function exactly and refuses what it cannot print."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import plant_kernels

from jaxmpc import cable_robot as cr
from jaxmpc import rollout as ro
from jaxmpc.core import ckernel
from jaxmpc.plants import cable_ckernel

jax.config.update("jax_enable_x64", True)

pytestmark = pytest.mark.skipif(not ckernel.available(),
                                reason="no C++ compiler: the cpu_kernel backend is unavailable")

# The kernel runs the same scalar code (cable_kernels.advance) with the RK4 stages written
# out instead of scanned, compiled without FMA contraction or reassociation: the same
# operations in the same order, so equal up to a few ulps of the state (~1e-16 m) where
# XLA orders or fuses a step differently. Tensions are ~1 N and pass through more
# operations: 1e-13 N.
SAME_CODE_ATOL = 1e-14
TENSION_ATOL = 1e-13
N = 5  # variants: fewer than one vector (W = 8), so the padding lanes are exercised


@pytest.fixture(scope="module")
def batch():
    return plant_kernels.batch(N)


def _jit(fn, *args):
    return jax.jit(fn)


def test_kernel_equals_the_xla_step(batch):
    plant_kernels.check_step_equals_xla(cable_ckernel.step, batch, _jit, SAME_CODE_ATOL)
    # With the tensions of the first evaluation, per-variant parameters.
    p = batch[0]
    args = plant_kernels.per_variant_args(batch)
    (s1, t1), (s2, t2) = (
        plant_kernels.per_variant(cable_ckernel.step_with_tensions, p, _jit, args)(*args),
        plant_kernels.per_variant(cr.step_with_tensions, p, _jit, args)(*args))
    plant_kernels.close(s1, s2, SAME_CODE_ATOL)
    plant_kernels.close(t1, t2, TENSION_ATOL)


def test_gradients_go_through_the_xla_step(batch):
    plant_kernels.check_gradients_are_xla(cable_ckernel.step, batch)


def test_closed_loop_on_cpu_kernel_equals_jax():
    # 0.1 s of the position PID (the plant is what differs; the PID compiles in a
    # fraction of the MPC's time) on two variants of different mass: every metric within
    # 1e-9 relative (the plant steps differ by round-off, which the quantised encoders
    # could amplify only by flipping a count: none flips on this run).
    r = plant_kernels.closed_loops(("jax", "cpu_kernel"), _jit, "pid", 0.1, masses=(1.0, 1.1))
    plant_kernels.check_same_metrics(r["jax"], r["cpu_kernel"])


def test_generator_prints_a_function_exactly_and_names_what_it_cannot():
    # The same float64 operations, so bit for bit (compiled without contraction).
    def f(a, b):
        x = a[0, :] * b[1, :] + jnp.sqrt(a[1, :] ** 2 + 1.0)
        y = jnp.where(x > 2.0, x, -x) / b[0, :]
        return jnp.stack([x, y, jnp.maximum(x, y), jnp.abs(y), (x > 2.0).astype(x.dtype)])

    rng = np.random.default_rng(0)
    a, b = rng.uniform(0, 3, (2, 16)), rng.uniform(0.5, 1.5, (2, 16))
    out = jax.jit(ckernel.kernel(f, (2, 2), np.float64))(a, b)
    ref = jax.vmap(lambda a, b: f(a[:, None], b[:, None])[:, 0], in_axes=(1, 1), out_axes=1)(a, b)
    np.testing.assert_array_equal(np.asarray(out), np.asarray(ref))
    with pytest.raises(ckernel.Unsupported, match="'tanh'"):
        ckernel.source(lambda a: jnp.tanh(a), (1,), np.float64)
    with pytest.raises(ckernel.Unsupported, match="mul on computed"):  # integer arithmetic
        ckernel.source(lambda a: ((a > 0).astype(jnp.int32) * 2).astype(a.dtype), (1,),
                       np.float64)
    with pytest.raises(ValueError, match="dtype"):
        ckernel.source(lambda a: a, (1,), np.int32)


def test_cpu_kernel_backend_is_for_the_robot_only():
    with pytest.raises(ValueError, match="'cpu_kernel' exists for"):
        ro.LoopConfig(plant="pendulum", task="velocity", backend="cpu_kernel")


def test_kernel_under_an_outer_vmap():
    # A screening vmaps candidates over a vmap of variants: the kernel then runs once per
    # leading index (`vmap_method="broadcast_all"`), the same arithmetic: bit for bit.
    def f(a):
        return jnp.stack([a[0, :] * a[1, :] + 1.0, a[0, :] / a[1, :]])

    k = ckernel.kernel(f, (2,), np.float64)
    x = np.random.default_rng(1).uniform(0.5, 2.0, (3, 2, 8))
    np.testing.assert_array_equal(np.asarray(jax.jit(jax.vmap(k))(x)),
                                  np.stack([np.asarray(k(xi)) for xi in x]))


def _small_linear_algebra(a):
    """A function of one variant's (12, 1) scalars using what the control step uses:
    matrix products, reductions, jnp.diagonal (a gather behind a platform switch), iota
    (jnp.eye), a transpose, a pad, a split, unpacking (slices, or `unstack` on newer
    jax), a concatenation along an inner axis, sin and cos, and a cond on a computed
    bool."""
    x = a[:, 0]
    A, v = x[:9].reshape(3, 3), x[9:12]
    y = A @ v
    v0, v1, v2 = v
    head, tail = jnp.split(v, [1])
    branch = jax.lax.cond(jnp.any(v > 1.0), lambda: y * 2.0, lambda: y - 1.0)
    return jnp.concatenate([
        y, A.T @ y, jnp.diagonal(A), jnp.sum(A, axis=0) + jnp.max(A, axis=1) - jnp.min(v),
        jnp.eye(3) @ v, jnp.pad(v, (1, 1), constant_values=2.0), jnp.sin(v) * jnp.cos(v),
        jnp.stack([v2 * v0, v1]), tail - head, jnp.concatenate([A, A[:, :1]], axis=1).ravel(),
        branch])[:, None]


def test_generator_prints_products_reductions_gathers_and_branches():
    # Against XLA on 16 variants, some taking each branch of the cond. 1e-14 relative:
    # XLA's sin and cos are its own polynomials (libm's differ by an ulp), and XLA may
    # sum a product in another order; everything else is the same operations.
    a = np.random.default_rng(2).uniform(0.2, 1.4, (12, 16))
    out = np.asarray(jax.jit(ckernel.kernel(_small_linear_algebra, (12,), np.float64))(a))
    ref = np.asarray(jax.vmap(lambda c: _small_linear_algebra(c[:, None])[:, 0],
                              in_axes=1, out_axes=1)(a))
    taken = np.any(a[9:12] > 1.0, axis=0)
    assert taken.any() and not taken.all()
    np.testing.assert_allclose(out, ref, rtol=1e-14, atol=1e-15)


def test_native_call_equals_the_batched_kernel():
    # One variant through ctypes (width 1) against its lane of the W-wide kernel: the
    # same statements on one lane instead of eight, so bit for bit.
    a = np.random.default_rng(3).uniform(0.2, 1.4, (12, 8))
    batched = np.asarray(ckernel.kernel(_small_linear_algebra, (12,), np.float64)(a))
    native = ckernel.Native(_small_linear_algebra, (12,), np.float64)
    for j in range(a.shape[1]):
        np.testing.assert_array_equal(native(a[:, j]), batched[:, j])
    with pytest.raises(ValueError, match=r"input 0 has shape \(5,\); expected \(12,\)"):
        native(a[:5, 0])
    with pytest.raises(ValueError, match="input 0 has shape"):
        native(1.0)  # never broadcast
