"""Closed-loop throughput of both plants over batch sizes, until memory runs out.

`jit(vmap(rollout))` on JAX's default device, float32: the pendulum under
velocity MPC and the cable robot under position MPC (FK, model terms, RK4 x 2
plant, metrics), variants differing in plant and model mass and H_p. For each
batch: variant-steps per second (median of repeats, compile excluded) and the
first call's seconds. A batch that fails to allocate (RESOURCE_EXHAUSTED)
ends that plant's list. `--backends jax pallas` runs the robot on both plant
steps (XLA's, and the fused kernel of `jaxmpc.plants.cable_pallas`).

Usage:
  python benchmarks/closed_loop_throughput.py --batches 10000 100000 1000000   # GPU
  JAXMPC_SMOKE=1 JAX_PLATFORMS=cpu python benchmarks/closed_loop_throughput.py
"""

from __future__ import annotations

import argparse
import sys
from functools import partial
from pathlib import Path

import jax

sys.path.insert(0, str(Path(__file__).parent))

from _bench import SMOKE, batched_scenario, device_line, median_time  # noqa: E402

from jaxmpc import rollout as ro  # noqa: E402

TARGETS = {"pendulum": 2e9, "cable_robot": 2e8}  # one H100 (issue 13)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batches", type=int, nargs="*",
                    default=[16, 64] if SMOKE else [10_000, 100_000, 1_000_000])
    ap.add_argument("--duration", type=float, default=0.02 if SMOKE else 0.4,
                    help="simulated seconds per variant")
    ap.add_argument("--repeats", type=int, default=1 if SMOKE else 3)
    ap.add_argument("--plants", nargs="*", default=["pendulum", "cable_robot"])
    ap.add_argument("--backends", nargs="*", default=["jax"],
                    help="robot plant steps to run (jax, pallas); the pendulum runs on jax")
    args = ap.parse_args()
    print(device_line())
    rows = []
    runs = [(plant, b) for plant in args.plants
            for b in (args.backends if plant == "cable_robot" else ["jax"])]
    for plant, backend in runs:
        task = "velocity" if plant == "pendulum" else "position"
        cfg = ro.LoopConfig(plant=plant, task=task, controller="mpc", duration=args.duration,
                            backend=backend, sensor_noise=False)  # noise-free variants
        run = jax.jit(jax.vmap(partial(ro.rollout, cfg)))
        for n in args.batches:
            try:
                sc = batched_scenario(ro.default_scenario(cfg), n)
                t, first = median_time(run, sc, repeats=args.repeats)
            except Exception as e:  # noqa: BLE001 - XlaRuntimeError has no public type
                if "RESOURCE_EXHAUSTED" in str(e) or "out of memory" in str(e).lower():
                    print(f"  {plant} batch {n}: out of memory, stopping", flush=True)
                    break
                raise
            rate = n * cfg.n_steps / t
            rows.append((plant, backend, n, cfg.n_steps, rate, t, first))
            print(f"  {plant} ({backend}) batch {n}: {rate:.3e} variant-steps/s (run {t:.2f} s, "
                  f"first call {first:.1f} s)", flush=True)
    print()
    print(f"{'plant':<12} {'backend':<7} {'batch':>9} {'steps':>6} {'v-steps/s':>11} "
          f"{'target':>9} {'run [s]':>8} {'first call [s]':>15}")
    for plant, backend, n, steps, rate, t, first in rows:
        print(f"{plant:<12} {backend:<7} {n:>9} {steps:>6} {rate:>11.3e} {TARGETS[plant]:>9.0e} "
              f"{t:>8.2f} {first:>15.1f}")


if __name__ == "__main__":
    main()
