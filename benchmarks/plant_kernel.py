"""The robot's plant step: XLA's fusions against the one fused Pallas kernel.

`jit(vmap)` of `--steps` plant steps (RK4 x 2 substeps, 2 ms, a `fori_loop`
that feeds each step's state to the next) over a batch of variants that differ
in mass, pose, twist and torques, on JAX's default device. For each batch and
step kind ("jax": `cable_robot.step`; "pallas": `jaxmpc.plants.cable_pallas`):
variant-steps per second (median, compile excluded), the first call's seconds,
and XLA's bytes accessed per variant-step (the kernel's own traffic is not
counted by XLA: it reads its inputs and writes its outputs once, about 0.5 kB).
Then both kinds' final states are compared: the largest position difference,
in float32 here (and with --x64, in float64).

Usage:
  python benchmarks/plant_kernel.py --batches 10000 100000 1000000     # GPU
  JAXMPC_SMOKE=1 JAX_PLATFORMS=cpu python benchmarks/plant_kernel.py   # smoke (interpreter)
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))

from _bench import SMOKE, device_line, median_time  # noqa: E402

from jaxmpc import cable_robot  # noqa: E402
from jaxmpc.plants import cable_pallas  # noqa: E402

STEPS = {"jax": cable_robot.step, "pallas": cable_pallas.step}


def inputs(n: int, seed: int = 0):
    """(params, state, torque) of n variants, each with a leading axis n."""
    p = cable_robot.default_params()
    rng = np.random.default_rng(seed)
    dt = jnp.result_type(float)
    st = cable_robot.initial_state(p, jnp.zeros(3, dt), jnp.array([1.0, 0, 0, 0], dt))
    tile = lambda x: jnp.broadcast_to(jnp.asarray(x, dt), (n,) + jnp.shape(x))  # noqa: E731
    ps = jax.tree_util.tree_map(tile, p)
    ps = dataclasses.replace(ps, mass=ps.mass * jnp.asarray(1 + rng.uniform(-0.3, 0.3, n), dt))
    state = jax.tree_util.tree_map(tile, st)
    state = state._replace(
        position=state.position + jnp.asarray(rng.uniform(-0.05, 0.05, (n, 3)), dt),
        velocity=jnp.asarray(rng.uniform(-0.3, 0.3, (n, 3)), dt),
        angular_velocity=jnp.asarray(rng.uniform(-0.1, 0.1, (n, 3)), dt))
    torque = jnp.asarray(rng.uniform(0.2, 1.0, (n, 6)), dt)
    return ps, state, torque


def stepper(step, steps: int):
    """jit(vmap) of `steps` plant steps of 2 ms from each variant's state."""

    def one(p, state, torque):
        return jax.lax.fori_loop(0, steps, lambda i, s: step(p, s, torque, 2e-3), state)

    return jax.jit(jax.vmap(one))


def bytes_per_variant_step(compiled, n: int) -> float:
    """XLA's bytes accessed per variant of one step (it counts a loop body once)."""
    c = compiled.cost_analysis()
    c = (c[0] if isinstance(c, (list, tuple)) else c) or {}
    return float(c.get("bytes accessed", np.nan)) / n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batches", type=int, nargs="*",
                    default=[256] if SMOKE else [10_000, 100_000, 1_000_000])
    ap.add_argument("--steps", type=int, default=2 if SMOKE else 20)
    ap.add_argument("--repeats", type=int, default=1 if SMOKE else 5)
    ap.add_argument("--kinds", nargs="*", default=list(STEPS))
    ap.add_argument("--x64", action="store_true", help="float64 (the agreement check)")
    args = ap.parse_args()
    if args.x64:
        jax.config.update("jax_enable_x64", True)
    print(device_line())
    print(f"robot plant step (RK4 x 2, 2 ms), {args.steps} steps per call, "
          f"{'float64' if args.x64 else 'float32'}, median of {args.repeats}")
    rows = []
    for n in args.batches:
        x = inputs(n)
        finals = {}
        for kind in args.kinds:
            t0 = time.perf_counter()
            f = stepper(STEPS[kind], args.steps).lower(*x).compile()
            compile_s = time.perf_counter() - t0
            t, first = median_time(f, *x, repeats=args.repeats)
            first += compile_s
            finals[kind] = np.asarray(f(*x).position, np.float64)
            nbytes = bytes_per_variant_step(f, n)
            rate = n * args.steps / t
            rows.append((n, kind, rate, first, nbytes))
            print(f"  batch {n} {kind}: {rate:.3e} variant-steps/s (first call {first:.1f} s; "
                  f"XLA bytes {nbytes:.3g}/variant-step)", flush=True)
        if len(finals) == 2:
            d = np.max(np.abs(finals["jax"] - finals["pallas"]))
            print(f"  batch {n}: max |position(jax) - position(pallas)| after {args.steps} "
                  f"steps = {d:.3g} m", flush=True)
    print()
    print(f"{'batch':>9} {'kind':<7} {'v-steps/s':>11} {'first call [s]':>15} "
          f"{'XLA bytes/v-step':>17}")
    for n, kind, rate, first, nbytes in rows:
        print(f"{n:>9} {kind:<7} {rate:>11.3e} {first:>15.1f} {nbytes:>17.3g}")


if __name__ == "__main__":
    main()
