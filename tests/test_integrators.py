"""integrators.rk4: its three stage forms, against the exact solution (float64)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmpc.core import integrators

jax.config.update("jax_enable_x64", True)

A = jnp.array([[0.0, 1.0], [-4.0, -0.3]])  # a damped oscillator y' = A y
H = 0.01
# RK4's local error is O(h^5): about |A|^5 h^5 / 120 ~ 1e-10 here; 1e-9 leaves room.
LOCAL_ERROR = 1e-9
SAME_ARITHMETIC = 1e-14  # the forms do the same operations, in another order at most


def _exact(y0):
    return jax.scipy.linalg.expm(A * H) @ y0


@pytest.mark.parametrize("stages", ["scan", "unrolled", "fori"])
def test_rk4_matches_the_exact_step(stages):
    y0 = jnp.array([1.0, -0.5])
    y1 = integrators.rk4(lambda y: A @ y, y0, H, stages)
    np.testing.assert_allclose(y1, _exact(y0), atol=LOCAL_ERROR)
    np.testing.assert_allclose(y1, integrators.rk4(lambda y: A @ y, y0, H, "unrolled"),
                               atol=SAME_ARITHMETIC)


@pytest.mark.parametrize("stages", ["scan", "unrolled"])
def test_rk4_aux_is_the_first_stage_at_y(stages):
    y0 = jnp.array([1.0, -0.5])
    f = lambda y: (A @ y, {"energy": y @ y})  # noqa: E731
    y1, aux = integrators.rk4(f, y0, H, stages, has_aux=True)
    np.testing.assert_allclose(y1, integrators.rk4(lambda y: A @ y, y0, H, stages), atol=0)
    np.testing.assert_allclose(aux["energy"], y0 @ y0, atol=0)


def test_rk4_aux_refuses_fori_and_bad_stages():
    with pytest.raises(ValueError, match="has_aux"):
        integrators.rk4(lambda y: (y, y), jnp.ones(2), H, "fori", has_aux=True)
    with pytest.raises(ValueError, match="stages"):
        integrators.rk4(lambda y: y, jnp.ones(2), H, "loop")
