"""Input checks of the laws: each raises a ValueError naming the argument and its
allowed range when the value is concrete (nothing is raised under tracing)."""

from __future__ import annotations

import operator
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np

from jaxmpc.core.pytree import is_concrete

HP_MAX = 64
"""Default static maximum horizon of the masked (general and preview) laws."""

PREDICTORS = ("published", "eq20")
SOLVERS = ("lapack", "block")

Predictor = Literal["published", "eq20"]



# ------------------------------------------------------------------ checks


def concrete_values(x) -> np.ndarray | None:
    """x as a float64 numpy array, or None when it is traced (cannot be checked)."""
    if not is_concrete(x):
        return None
    try:
        return np.asarray(x, dtype=np.float64)
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return None


def first_bad(arr: np.ndarray, bad: np.ndarray):
    return arr.reshape(-1)[np.argmax(bad.reshape(-1))].item()


def check_max_horizon(Hp_max, name: str = "Hp_max") -> int:
    """Validates the static maximum horizon; returns it as a Python int.

    Raises:
      ValueError: unless `Hp_max` is an integer >= 1.
    """
    try:
        value = operator.index(Hp_max)
    except TypeError:
        raise ValueError(
            f"{name}: got {Hp_max!r}; expected a static Python int >= 1 (it fixes array shapes)"
        ) from None
    if value < 1:
        raise ValueError(f"{name}: got {value}; expected an integer >= 1")
    return value


def check_horizon(Hp, name: str = "Hp", Hp_max: int | None = None) -> None:
    """Validates a prediction horizon before tracing.

    H_p may be an integer or (for the closed forms) a real number, and may be
    batched (any shape): every entry is checked. Nothing is raised when `Hp` is
    traced; see `horizon_is_valid` for the in-graph flag.

    Args:
      Hp: horizon [samples], any shape.
      name: the argument's name, for the message.
      Hp_max: upper bound (the static maximum of a masked law), or None.
    Raises:
      ValueError: naming `name` and the allowed range, when some entry is not
        finite, is < 1 or is > Hp_max.
    """
    arr = concrete_values(Hp)
    if arr is None:
        return
    hi = np.inf if Hp_max is None else Hp_max
    bad = ~np.isfinite(arr) | (arr < 1) | (arr > hi)
    if np.any(bad):
        rng = f"[1, {Hp_max}]" if Hp_max is not None else "[1, inf)"
        extra = f" (the static maximum horizon Hp_max={Hp_max})" if Hp_max is not None else ""
        raise ValueError(
            f"{name}: got {first_bad(arr, bad)!r}; expected a finite prediction horizon in "
            f"{rng}{extra}"
        )


def check_control_horizon(Hc, Hp=None, name: str = "Hc") -> int:
    """Validates the control horizon H_c (static) against H_p; returns int(Hc).

    Args:
      Hc: control horizon [samples], a Python int (it fixes array shapes).
      Hp: the prediction horizon (any shape), or None. Only checked when concrete.
    Raises:
      ValueError: unless Hc is an int >= 1 and Hc <= floor(Hp) for every entry of
        a concrete Hp.
    """
    try:
        value = operator.index(Hc)
    except TypeError:
        raise ValueError(
            f"{name}: got {Hc!r}; expected a static Python int >= 1 (it fixes array shapes; "
            "mark it static under jit)"
        ) from None
    if value < 1:
        raise ValueError(f"{name}: got {value}; expected a control horizon >= 1")
    arr = None if Hp is None else concrete_values(Hp)
    if arr is not None and arr.size and np.any(np.floor(arr) < value):
        raise ValueError(
            f"{name}: got {value}; expected 1 <= {name} <= Hp, but Hp = "
            f"{first_bad(arr, np.floor(arr) < value)!r}"
        )
    return value


def check_sampling_period(Ts, name: str = "Ts") -> None:
    """Raises ValueError when a concrete sampling period [s] is not finite and > 0."""
    arr = concrete_values(Ts)
    if arr is None:
        return
    bad = ~np.isfinite(arr) | (arr <= 0)
    if np.any(bad):
        raise ValueError(
            f"{name}: got {first_bad(arr, bad)!r}; expected a finite sampling period in "
            "(0, inf) s"
        )


def _square(x, name: str, what: str) -> np.ndarray | None:
    """Refuses a non-square x (..., n, n); returns its concrete values (None if traced)."""
    shape = jnp.shape(x)
    if len(shape) < 2 or shape[-1] != shape[-2]:
        raise ValueError(f"{name}: got shape {shape}; expected a square (n, n) {what}")
    return concrete_values(x)


def check_torque_constant(K_tau, name: str = "K_tau") -> None:
    """Checks a concrete K_tau (..., n, n) [N m/A]: square, diagonal, invertible.

    Raises:
      ValueError: naming `name`, when it is not square, has a non-zero
        off-diagonal entry (the laws only use the diagonal), or has a zero or
        non-finite diagonal entry (singular).
    """
    arr = _square(K_tau, name, "diagonal matrix")
    if arr is None:
        return
    shape = arr.shape
    diag = np.diagonal(arr, axis1=-2, axis2=-1)
    bad = ~np.isfinite(diag) | (diag == 0)
    if np.any(bad):
        raise ValueError(
            f"{name}: singular: diagonal entry {first_bad(diag, bad)!r}; expected finite, "
            "non-zero torque constants on the diagonal [N m/A]"
        )
    off = arr * (1 - np.eye(shape[-1]))
    if np.any(off != 0):
        raise ValueError(
            f"{name}: has off-diagonal entries (max |.| = {np.max(np.abs(off)):g}); expected a "
            "diagonal matrix (the laws divide by its diagonal)"
        )


def check_weights(Q, lam, names: tuple[str, str] = ("Q", "lam")) -> None:
    """Checks concrete weights of the general MPC: Q (..., n, n) symmetric
    positive definite, lam (..., n, n) symmetric positive semi-definite.

    Raises:
      ValueError: naming the offending argument.
    """
    for x, name, strict in ((Q, names[0], True), (lam, names[1], False)):
        arr = _square(x, name, "matrix")
        if arr is None:
            continue
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name}: has non-finite entries")
        sym = 0.5 * (arr + np.swapaxes(arr, -1, -2))
        scale = max(np.max(np.abs(arr)), np.finfo(np.float64).tiny)
        if np.max(np.abs(arr - sym)) > 1e-6 * scale:
            raise ValueError(f"{name}: expected a symmetric matrix")
        low = np.min(np.linalg.eigvalsh(sym))
        if (strict and low <= 0) or (not strict and low < -1e-9 * scale):
            kind = "positive definite" if strict else "positive semi-definite"
            raise ValueError(f"{name}: smallest eigenvalue {low:g}; expected {kind}")


def check_predictor(predictor) -> None:
    if predictor not in PREDICTORS:
        raise ValueError(f"predictor: got {predictor!r}; expected one of {PREDICTORS}")


def check_vector_shapes(n: int, **vectors) -> None:
    for name, v in vectors.items():
        if v is not None and jnp.shape(v) != (n,):
            raise ValueError(f"{name}: got shape {jnp.shape(v)}; expected ({n},) for n={n} joints")


def check_model(M, h_n, K_tau) -> int:
    shape = jnp.shape(M)
    if len(shape) != 2 or shape[0] != shape[1]:
        raise ValueError(f"M: got shape {shape}; expected a square (n, n) inertia matrix")
    n = shape[0]
    if jnp.shape(K_tau) != (n, n):
        raise ValueError(f"K_tau: got shape {jnp.shape(K_tau)}; expected ({n}, {n})")
    check_vector_shapes(n, h_n=h_n)
    check_torque_constant(K_tau)
    return n


def check_r_future(r_future, n: int, Hp, Hp_max: int | None = None) -> int:
    shape = jnp.shape(r_future)
    if len(shape) != 2 or shape[1] != n or shape[0] < 1:
        raise ValueError(f"r_future: got shape {shape}; expected (Hp_max, {n})")
    if Hp_max is not None and shape[0] != Hp_max:
        raise ValueError(
            f"r_future: got {shape[0]} rows; expected Hp_max = {Hp_max} rows (r_future[n-1] is "
            "the reference n samples ahead)"
        )
    check_horizon(Hp, Hp_max=shape[0])
    return shape[0]


def horizon_is_valid(Hp, Hc: int = 1, Hp_max: int | None = None) -> jax.Array:
    """In-graph flag: True where Hc <= floor(Hp) (so Hp >= 1) and Hp <= Hp_max.

    Use it inside a jitted or vmapped sweep, where the laws cannot raise: they
    clip a traced horizon into its valid range (finite output), and this flag
    tells which variants were invalid. Works on any shape.
    """
    Hp = jnp.asarray(Hp)
    ok = jnp.isfinite(Hp) & (jnp.floor(Hp) >= max(int(Hc), 1))
    if Hp_max is not None:
        ok = ok & (Hp <= Hp_max)
    return ok
