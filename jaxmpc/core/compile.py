"""Compiling a lowered function with XLA's fast-compile options on a CPU."""

from __future__ import annotations

import jax

FAST_COMPILE = {"xla_backend_optimization_level": 0, "xla_cpu_use_fusion_emitters": False}
"""XLA's CPU optimisation off: about 6x faster to compile the robot loop, same results
to ~1e-5 relative (`jaxmpc reproduce --quick`, `StabilityConfig.fast_compile`)."""


def compile_lowered(lowered, fast: bool):
    """`lowered.compile()`; with `fast` on a CPU, with FAST_COMPILE (the default options
    where this XLA refuses them)."""
    if fast and jax.default_backend() == "cpu":
        try:
            return lowered.compile(FAST_COMPILE)
        except Exception:  # noqa: BLE001 - an XLA without these options: default build
            pass
    return lowered.compile()


__all__ = ["FAST_COMPILE", "compile_lowered"]
