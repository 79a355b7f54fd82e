"""Closed-loop sweep throughput: the cable robot under position MPC with forward
kinematics and the substepped plant (the project's main job).

Prints, measured in one run on whatever device JAX sees:
  * variant-steps per second and per-step latency of `vmap(rollout)` at several
    batch sizes (compile excluded, median of repeats);
  * the speed-up over a per-variant Python loop of the same jitted rollout
    without vmap, and over a plain NumPy closed loop vectorised over the SAME
    batch, in the SAME dtype, at every batch size (like for like);
  * first, a check that the NumPy loop is the same closed loop: on a few
    variants, in float64, its angles and currents equal `jaxmpc.rollout`'s
    traces to NUMPY_THETA_TOL / NUMPY_U_TOL (the script stops otherwise);
  * how time grows with the variant count and with the horizon length;
  * the (measured or projected) time of the shipped 105k-variant robot sweep.

Usage:
  python benchmarks/sweep_throughput.py                   # CPU sizes, float32
  python benchmarks/sweep_throughput.py --dtype float64
  python benchmarks/sweep_throughput.py --gpu             # GPU sizes (1e3 .. 1e6)
  python benchmarks/sweep_throughput.py --batches 4 --duration 0.02 --loop-variants 2  # smoke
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
from jaxmpc.core.pytree import cast  # noqa: E402

jax.config.update("jax_enable_x64", True)  # float64 for the check; the timed runs cast

# NumPy against jaxmpc.rollout, float64, quantised encoders. The two compute the
# same arithmetic in a different order (~1e-16 relative per operation), so the
# true angles agree to ~1e-13 rad over 0.1 s and every encoder reading is the
# same (a reading flips only if a true angle sits within ~1e-13 rad of a count
# boundary; the check would then fail loudly, not pass quietly). The currents
# then agree to the rounding of law (30): its 2/(P1 Ts^2) ~ 1e5 gain on
# ~1e-16-relative differences of M and h.
NUMPY_THETA_TOL = 1e-11  # [rad]; measured 2.8e-14 over 0.1 s
NUMPY_U_TOL = 1e-9  # [A]; measured 2.4e-15
CHECK_VARIANTS = 4


def _batch(base: ro.Scenario, n: int, seed: int = 0) -> ro.Scenario:
    """n variants: Hp in 4..24 and +-20 % end-effector mass error (the draws of
    numpy_closed_loop.variant_values)."""
    import numpy_closed_loop as ncl

    hp, mass = ncl.variant_values(n, float(np.asarray(base.model.mass)), seed)
    hp = jnp.asarray(hp, base.mpc.Hp.dtype)
    mass = jnp.asarray(mass, base.model.mass.dtype)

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


def check_numpy_equals_jax(cfg: ro.LoopConfig, n_variants: int = CHECK_VARIANTS,
                           duration: float = 0.1) -> dict:
    """Runs both closed loops in float64 on a few variants; raises on disagreement."""
    import numpy_closed_loop as ncl

    cfg = cfg.replace(duration=duration, traces=True)
    base = cast(ro.default_scenario(cfg), jnp.float64)
    sc = _batch(base, n_variants)
    m = jax.jit(jax.vmap(partial(ro.rollout, cfg)))(sc)
    hp, mass = ncl.variant_values(n_variants, float(np.asarray(base.model.mass)))
    _, rec = ncl.simulate(cfg, base, hp, mass, cfg.n_steps, np.float64, record=True)
    d_theta = float(np.max(np.abs(np.asarray(m.traces.y).transpose(1, 0, 2) - rec["theta"])))
    d_u = float(np.max(np.abs(np.asarray(m.traces.u).transpose(1, 0, 2) - rec["u"])))
    print(f"NumPy vs jaxmpc.rollout, float64, {n_variants} variants x {cfg.n_steps} steps: "
          f"max |d theta| {d_theta:.2e} rad (tol {NUMPY_THETA_TOL:g}), max |d u| {d_u:.2e} A "
          f"(tol {NUMPY_U_TOL:g})")
    if not (d_theta <= NUMPY_THETA_TOL and d_u <= NUMPY_U_TOL):
        raise SystemExit("the NumPy baseline is not the same closed loop: no comparison made")
    return dict(theta=d_theta, u=d_u)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--gpu", action="store_true", help="GPU batch sizes")
    ap.add_argument("--batches", type=int, nargs="*")
    ap.add_argument("--duration", type=float, default=0.2, help="simulated seconds per variant")
    ap.add_argument("--loop-variants", type=int, default=8)
    ap.add_argument("--dtype", choices=("float32", "float64"), default="float32",
                    help="dtype of the timed JAX and NumPy runs (the check is float64)")
    ap.add_argument("--no-numpy", action="store_true", help="skip the NumPy baseline")
    args = ap.parse_args()
    batches = args.batches or ([1_000, 10_000, 100_000, 1_000_000] if args.gpu
                               else [16, 256, 2048])
    cfg = ro.LoopConfig(plant="cable_robot", task="position", controller="mpc",
                        duration=args.duration)
    dtype = jnp.dtype(args.dtype)
    if not args.no_numpy:
        check_numpy_equals_jax(cfg)
    base = cast(ro.default_scenario(cfg), dtype)
    steps = cfg.n_steps
    device = jax.devices()[0]
    print(f"device: {device.device_kind} ({device.platform}), jax {jax.__version__}, "
          f"{steps} steps of {cfg.Ts * 1e3:g} ms, substeps={base.plant.substeps}, "
          f"fk_iterations={cfg.fk_iterations}, {args.dtype} (JAX and NumPy)")

    run = jax.jit(jax.vmap(partial(ro.rollout, cfg)))
    rows = []
    for n in batches:
        sc = _batch(base, n)
        t_compile = time.perf_counter()
        jax.block_until_ready(run(sc))
        t_compile = time.perf_counter() - t_compile
        t = _median_time(run, sc)
        np_rate = None
        if not args.no_numpy:
            import numpy_closed_loop as ncl

            np_rate = ncl.throughput(cfg, base, n, steps, dtype=np.dtype(args.dtype))
        rows.append((n, t, n * steps / t, t / steps * 1e6, t_compile, np_rate))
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

    print()
    print(f"{'variants':>10} {'wall [s]':>10} {'variant-steps/s':>16} {'step latency [us]':>18}"
          f" {'compile [s]':>12} {'NumPy same batch':>17} {'JAX / NumPy':>12}")
    for n, t, rate, lat, tc, np_rate in rows:
        npc = f"{np_rate:>17.3e} {rate / np_rate:>11.1f}x" if np_rate else f"{'-':>17} {'-':>12}"
        print(f"{n:>10} {t:>10.3f} {rate:>16.3e} {lat:>18.1f} {tc:>12.1f} {npc}")
    print()
    print(f"per-variant jitted loop (no vmap): {loop_rate:.3e} variant-steps/s; "
          f"vmap best / loop = {best / loop_rate:.1f}x")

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
