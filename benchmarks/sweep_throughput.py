"""Closed-loop sweep throughput: the cable robot under position MPC with forward
kinematics and the substepped plant (the project's main job).

Prints, measured in one run on whatever device JAX sees:
  * variant-steps per second and per-step latency of `vmap(rollout)` at several
    batch sizes (compile excluded, median of repeats);
  * the speed-up over a per-variant Python loop of the same jitted rollout
    without vmap, and over a plain NumPy closed loop (vectorised over the batch);
  * how time grows with the variant count and with the horizon length;
  * the (measured or projected) time of the shipped 105k-variant robot sweep.

Usage:
  python benchmarks/sweep_throughput.py                   # CPU sizes
  python benchmarks/sweep_throughput.py --gpu             # GPU sizes (1e3 .. 1e6)
"""

from __future__ import annotations

import argparse
import sys
import time
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))

from jaxmpc import rollout as ro  # noqa: E402
from jaxmpc import sweep  # noqa: E402


def _batch(base: ro.Scenario, n: int, seed: int = 0) -> ro.Scenario:
    """n variants: Hp in 4..24 and +-20 % end-effector mass error."""
    rng = np.random.default_rng(seed)
    hp = jnp.asarray(rng.integers(4, 25, n), base.mpc.Hp.dtype)
    mass = jnp.asarray(1 + rng.uniform(-0.2, 0.2, n), base.model.mass.dtype) * base.model.mass

    def one(h, m):
        import dataclasses

        return base._replace(mpc=base.mpc._replace(Hp=h),
                             model=dataclasses.replace(base.model, mass=m))

    return jax.vmap(one)(hp, mass)


def _median_time(f, *args, repeats: int = 3) -> float:
    jax.block_until_ready(f(*args))
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(f(*args))
        times.append(time.perf_counter() - t)
    return float(np.median(times))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--gpu", action="store_true", help="GPU batch sizes")
    ap.add_argument("--batches", type=int, nargs="*")
    ap.add_argument("--duration", type=float, default=0.2, help="simulated seconds per variant")
    ap.add_argument("--loop-variants", type=int, default=8)
    ap.add_argument("--numpy-variants", type=int, default=64)
    args = ap.parse_args()
    batches = args.batches or ([1_000, 10_000, 100_000, 1_000_000] if args.gpu
                               else [16, 256, 2048])
    cfg = ro.LoopConfig(plant="cable_robot", task="position", controller="mpc",
                        duration=args.duration)
    base = ro.default_scenario(cfg)
    steps = cfg.n_steps
    device = jax.devices()[0]
    print(f"device: {device.device_kind} ({device.platform}), jax {jax.__version__}, "
          f"{steps} steps of {cfg.Ts * 1e3:g} ms, substeps={base.plant.substeps}, "
          f"fk_iterations={cfg.fk_iterations}, float32")

    run = jax.jit(jax.vmap(partial(ro.rollout, cfg)))
    rows = []
    for n in batches:
        sc = _batch(base, n)
        t_compile = time.perf_counter()
        jax.block_until_ready(run(sc))
        t_compile = time.perf_counter() - t_compile
        t = _median_time(run, sc)
        rows.append((n, t, n * steps / t, t / steps * 1e6, t_compile))
    best = max(r[2] for r in rows)

    # Per-variant loop without vmap: the same rollout jitted for one variant.
    single = jax.jit(partial(ro.rollout, cfg))
    items = [jax.tree_util.tree_map(lambda x: x[i], _batch(base, args.loop_variants))
             for i in range(args.loop_variants)]
    jax.block_until_ready(single(items[0]))
    t = time.perf_counter()
    for it in items:
        jax.block_until_ready(single(it))
    loop_rate = args.loop_variants * steps / (time.perf_counter() - t)

    numpy_rate = None
    try:
        import numpy_closed_loop as ncl

        numpy_rate = ncl.throughput(cfg, base, args.numpy_variants, steps)
        numpy_one = ncl.throughput(cfg, base, 1, min(steps, 50))
    except ImportError as e:  # pragma: no cover - reported in the table
        print(f"(NumPy baseline unavailable: {e})")

    print()
    print(f"{'variants':>10} {'wall [s]':>10} {'variant-steps/s':>16} {'step latency [us]':>18}"
          f" {'compile [s]':>12}")
    for n, t, rate, lat, tc in rows:
        print(f"{n:>10} {t:>10.3f} {rate:>16.3e} {lat:>18.1f} {tc:>12.1f}")
    print()
    print(f"per-variant jitted loop (no vmap): {loop_rate:.3e} variant-steps/s; "
          f"vmap best / loop = {best / loop_rate:.1f}x")
    if numpy_rate is not None:
        print(f"plain NumPy closed loop, vectorised over {args.numpy_variants} variants: "
              f"{numpy_rate:.3e} variant-steps/s; vmap best / NumPy = {best / numpy_rate:.1f}x")
        print(f"plain NumPy closed loop, one variant at a time (a per-variant loop): "
              f"{numpy_one:.3e} variant-steps/s; vmap best / NumPy loop = {best / numpy_one:.1f}x")

    # Horizon length: Hp is data for the closed form, so cost should not depend on it.
    print()
    print(f"{'Hp':>6} {'variant-steps/s':>16}   (batch {batches[len(batches) // 2]})")
    n = batches[len(batches) // 2]
    for hp in (2, 14, 48):
        sc = _batch(base, n)
        sc = sc._replace(mpc=sc.mpc._replace(Hp=jnp.full_like(sc.mpc.Hp, hp)))
        t = _median_time(run, sc)
        print(f"{hp:>6} {n * steps / t:>16.3e}")

    spec = sweep.load_spec(Path(__file__).parents[1] / "sweeps" / "hp_mismatch_payload.toml")
    total = spec.n_variants * len(spec.controllers) * int(round(spec.duration / cfg.Ts))
    print()
    print(f"shipped robot sweep ({spec.n_variants} variants x {len(spec.controllers)} controllers"
          f" x {int(round(spec.duration / cfg.Ts))} steps): projected {total / best:.0f} s at the "
          f"best rate (PID rows are cheaper than MPC rows, so this is an upper bound)")


if __name__ == "__main__":
    main()
