"""Shared helpers of the benchmark scripts (not part of the package).

`SMOKE` (env JAXMPC_SMOKE=1) shrinks every size so a script finishes in
seconds: it checks that the script runs, not how fast anything is.
"""

from __future__ import annotations

import dataclasses
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

SMOKE = os.environ.get("JAXMPC_SMOKE", "") not in ("", "0")


def device_line() -> str:
    dev = jax.devices()[0]
    threads = os.environ.get("XLA_FLAGS", "")
    return (f"device: {dev.device_kind} ({dev.platform}), {len(jax.devices())} device(s), "
            f"jax {jax.__version__}, cpu cores visible {os.cpu_count()}"
            + (f", XLA_FLAGS={threads}" if threads else ""))


def batched_scenario(base, n: int, seed: int = 0):
    """n copies of a Scenario with a leading axis; the model's and the plant's
    masses vary by +-10 % (so nothing is constant-folded) and Hp in 4..24."""
    rng = np.random.default_rng(seed)
    tile = lambda x: jnp.broadcast_to(jnp.asarray(x), (n,) + jnp.shape(x))  # noqa: E731
    sc = jax.tree_util.tree_map(tile, base)
    dt = base.model.mass.dtype
    m_model = jnp.asarray(1 + rng.uniform(-0.1, 0.1, n), dt) * base.model.mass
    m_plant = jnp.asarray(1 + rng.uniform(-0.1, 0.1, n), dt) * base.plant.mass
    hp = jnp.asarray(rng.integers(4, 25, n), base.mpc.Hp.dtype)
    return sc._replace(model=dataclasses.replace(sc.model, mass=m_model),
                       plant=dataclasses.replace(sc.plant, mass=m_plant),
                       mpc=sc.mpc._replace(Hp=hp))


def median_time(f, *args, repeats: int = 5, min_time: float = 0.0) -> tuple[float, float]:
    """(median seconds per call after a warm-up, seconds of the first call
    (compile included)). Runs at least `repeats` calls and until `min_time` s."""
    t = time.perf_counter()
    jax.block_until_ready(f(*args))
    first = time.perf_counter() - t
    runs, total = [], 0.0
    while len(runs) < repeats or total < min_time:
        t = time.perf_counter()
        jax.block_until_ready(f(*args))
        runs.append(time.perf_counter() - t)
        total += runs[-1]
        if len(runs) > 1000:
            break
    return float(np.median(runs)), first
