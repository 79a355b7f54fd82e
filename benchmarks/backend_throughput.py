"""Closed-loop throughput of the hand-written JAX plants against MuJoCo MJX.

For both plants (pendulum: velocity MPC; robot: position MPC with forward
kinematics), at several batch sizes, the same `vmap(rollout)` runs once with
`backend="jax"` and once with `backend="mjx"`, in the same process on the same
device. Prints variant-steps per second, per-step latency and the JAX/MJX ratio, for
the closed loop and for the plant alone (open loop under the holding torque):
the controller (sensors, FK, model terms, law) is the same JAX code in both
closed loops, so it bounds the closed-loop ratio.

Usage:
  python benchmarks/backend_throughput.py                 # CPU sizes
  python benchmarks/backend_throughput.py --gpu           # GPU sizes
"""

from __future__ import annotations

import argparse
import time
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from jaxmpc import rollout as ro


def _batch(base: ro.Scenario, n: int) -> ro.Scenario:
    """n variants with different horizons (so nothing is constant-folded)."""
    hp = jnp.asarray(np.random.default_rng(0).integers(2, 20, n), base.mpc.Hp.dtype)
    return jax.vmap(lambda h: base._replace(mpc=base.mpc._replace(Hp=h)))(hp)


def _time(f, x, repeats: int) -> tuple[float, float]:
    t = time.perf_counter()
    jax.block_until_ready(f(x))
    compile_s = time.perf_counter() - t
    runs = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(f(x))
        runs.append(time.perf_counter() - t)
    return float(np.median(runs)), compile_s


def _plant_only(cfg: ro.LoopConfig, base: ro.Scenario, n: int, repeats: int):
    """Open-loop plant steps under the holding torque: (variant-steps/s, us/step, compile s)."""
    plant = ro.plant_functions(cfg)
    init = plant.initial_state(base.plant, base.reference)
    torque = ro.holding_current(cfg, base.plant, base.reference) * base.plant.torque_constant
    masses = jnp.linspace(0.9, 1.1, n, dtype=base.plant.mass.dtype) * base.plant.mass

    def one(m):
        import dataclasses

        p = dataclasses.replace(base.plant, mass=m)
        body = lambda s, _: (plant.step(p, s, torque, cfg.Ts), None)  # noqa: E731
        return jax.lax.scan(body, init, None, length=cfg.n_steps)[0]

    t, tc = _time(jax.jit(jax.vmap(one)), masses, repeats)
    return n * cfg.n_steps / t, t / cfg.n_steps * 1e6, tc


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--gpu", action="store_true")
    ap.add_argument("--batches", type=int, nargs="*")
    ap.add_argument("--duration", type=float, default=0.1, help="simulated seconds")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--plants", nargs="*", default=["pendulum", "cable_robot"])
    args = ap.parse_args()
    batches = args.batches or ([1024, 16384, 131072] if args.gpu else [1, 64, 1024])
    dev = jax.devices()[0]
    print(f"device: {dev.device_kind} ({dev.platform}); jax {jax.__version__}; float32; "
          f"{args.duration:g} s closed loop per variant")
    rows = []
    for plant in args.plants:
        task = "velocity" if plant == "pendulum" else "position"
        for n in batches:
            rates = {}
            for backend in ("jax", "mjx"):
                cfg = ro.LoopConfig(plant=plant, task=task, controller="mpc",
                                    duration=args.duration, backend=backend)
                sc = _batch(ro.default_scenario(cfg), n)
                f = jax.jit(jax.vmap(partial(ro.rollout, cfg)))
                t, tc = _time(f, sc, args.repeats)
                rates[backend] = (n * cfg.n_steps / t, t / cfg.n_steps * 1e6, tc)
                rates["plant-" + backend] = _plant_only(cfg, ro.default_scenario(cfg), n,
                                                        args.repeats)
            rows.append((plant, n, rates))
            print(f"  {plant} batch {n}: closed loop jax {rates['jax'][0]:.3g}, mjx "
                  f"{rates['mjx'][0]:.3g}; plant only jax {rates['plant-jax'][0]:.3g}, mjx "
                  f"{rates['plant-mjx'][0]:.3g} variant-steps/s (compiles "
                  + "/".join(f"{rates[k][2]:.0f}" for k in ("jax", "plant-jax", "mjx", "plant-mjx"))
                  + " s)", flush=True)
    print()
    print(f"{'plant':<12} {'what':<11} {'batch':>7} {'jax v-steps/s':>14} {'mjx v-steps/s':>14} "
          f"{'jax/mjx':>8} {'jax step [us]':>14} {'mjx step [us]':>14} "
          f"{'compile jax/mjx [s]':>20}")
    for plant, n, r in rows:
        for what, j, m in (("closed loop", r["jax"], r["mjx"]),
                           ("plant only", r["plant-jax"], r["plant-mjx"])):
            print(f"{plant:<12} {what:<11} {n:>7} {j[0]:>14.3e} {m[0]:>14.3e} "
                  f"{j[0] / m[0]:>8.1f} {j[1]:>14.1f} {m[1]:>14.1f} "
                  f"{j[2]:>9.1f}/{m[2]:<9.1f}")


if __name__ == "__main__":
    main()
