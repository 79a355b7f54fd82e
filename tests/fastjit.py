"""Compile-time helper for the claims tests (not a test file).

The claims tests run short closed loops whose cost is almost all XLA:CPU
compile time. `compiled(fn, *args)` compiles `fn` for `args` with XLA's
backend optimisation turned down (the options `jaxmpc reproduce --fast`
uses), which cuts the robot loop's compile about 3x. The numbers a test
compares are produced and checked inside the same compiled program, or
against references with tolerances far above any reassociation this changes.
"""

from __future__ import annotations

import jax

FAST_COMPILE = {"xla_backend_optimization_level": 0, "xla_cpu_use_fusion_emitters": False}


def compiled(fn, *args):
    """jax.jit(fn) compiled for args with FAST_COMPILE (default options if refused)."""
    lowered = jax.jit(fn).lower(*args)
    if jax.default_backend() == "cpu":
        try:
            return lowered.compile(FAST_COMPILE)
        except Exception:  # noqa: BLE001 - an XLA without these options
            pass
    return lowered.compile()
