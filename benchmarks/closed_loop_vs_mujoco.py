"""Robot closed loop in JAX against MuJoCo C's open-loop plant, one process.

JAX: `rollout` of the cable robot under position MPC (encoder, FK, model terms,
law (30), RK4 x substeps plant, metrics), float32, a batch of variants (plant and
model mass +-10 %, Hp 4..24) on JAX's default backend, batched as a sweep's chunk is
(`jaxmpc.core.batching.batched_program`: sharded over the devices, on a CPU each
device's rows in slices).

MuJoCo C: `mujoco.rollout.rollout` of the exported robot MJCF
(`jaxmpc.plants.mjx.cable_robot_model`: RK4, timestep T_s / substeps = 1 ms,
torque control at the holding torque, float64 as MuJoCo always is), the same
batch of initial states, `--threads` MjData (threads), plant only (no
controller at all). Its rate is counted in control periods (2 MuJoCo steps).

Both run the same integrator work per control period (RK4, 2 x 1 ms), so the
ratio is "closed loop in JAX" per "plant alone in C". Both get the same cores:
JAX splits them into `--cpu-devices` XLA devices (default: jaxmpc's,
`jaxmpc.core.devices`) and shards the batch over them, as `jaxmpc sweep` does;
MuJoCo is timed with `--threads` threads and with twice that, and the faster
counts (so oversubscribing the cores is tried for both). The two are timed in
alternation, `--repeats` rounds, medians, so a change of load hits both.

Usage:
  python benchmarks/closed_loop_vs_mujoco.py                  # batch 2048, 0.3 s
  python benchmarks/closed_loop_vs_mujoco.py --batches 256 2048 16384
  python benchmarks/closed_loop_vs_mujoco.py --cpu-devices 1     # one XLA device
  python benchmarks/closed_loop_vs_mujoco.py --noise-draws       # + the loop drawing noise
  python benchmarks/closed_loop_vs_mujoco.py --widths 0 128       # + one vmap a device, slices of 128
  python benchmarks/closed_loop_vs_mujoco.py --backends cpu_kernel  # + the plant step in C++
  JAXMPC_SMOKE=1 JAX_PLATFORMS=cpu python benchmarks/closed_loop_vs_mujoco.py
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from functools import partial
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))

from _bench import SMOKE, batched_scenario, device_line  # noqa: E402

from jaxmpc import rollout as ro  # noqa: E402
from jaxmpc.core import batching  # noqa: E402
from jaxmpc.core.devices import split_cpu  # noqa: E402
from jaxmpc.sweep import variant_sharding  # noqa: E402


def mujoco_runner(n: int, periods: int, threads: int):
    """(a function that runs MuJoCo C's plant once, its substeps, its close), the
    batch of n initial states of the JAX side's CoM offsets."""
    import mujoco
    from mujoco import rollout as mjr

    from jaxmpc import cable_robot
    from jaxmpc.plants import mjx as mjx_plants

    with jax.enable_x64(True):
        p = cable_robot.default_params()
        start = np.asarray(cable_robot.default_trajectory().start, np.float64)
        hold = np.asarray(cable_robot.bias(p, start, np.array([1.0, 0, 0, 0]), np.zeros(6)))
    mjm, _ = mjx_plants.cable_robot_model(p, position=tuple(start))
    substeps = p.substeps
    assert mjm.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    data = [mujoco.MjData(mjm) for _ in range(threads)]
    d = data[0]
    mujoco.mj_forward(mjm, d)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    state0 = np.empty(mujoco.mj_stateSize(mjm, spec))
    mujoco.mj_getState(mjm, d, state0, spec)
    rng = np.random.default_rng(0)
    states = np.tile(state0, (n, 1))
    states[:, 1:4] += rng.uniform(-0.01, 0.01, (n, 3))  # [time, qpos...]: CoM offsets
    nstep = periods * substeps
    ctrl = np.tile(hold, (n, 1, 1))  # (n, 1, nu): held over all steps
    out = np.empty((n, nstep, state0.size))
    pool = mjr.Rollout(nthread=threads)

    def run():
        pool.rollout([mjm], data, states, ctrl, nstep=nstep, state=out)
        assert np.all(np.isfinite(out[:, -1]))

    return run, substeps, pool.close


def jax_runner(n: int, periods: int, sensor_noise: bool = False, width="default",
               backend: str = "jax"):
    """(a function that runs the JAX closed loop once, its variant-steps): the batch
    sharded over every device of JAX's default backend and run as a sweep runs it
    (`batching.batched_program`: on a CPU each device's rows in slices of `width`,
    "default": jaxmpc's, None: one vmap). No variant has sensor noise (MuJoCo's side has
    no sensors), so by default the loop draws none; sensor_noise draws it anyway (a
    zero-std draw per step, the loop before LoopConfig.sensor_noise). backend: the
    plant step's (`LoopConfig.backend`: "cpu_kernel" runs it as one C++ kernel)."""
    cfg = ro.LoopConfig(plant="cable_robot", task="position", controller="mpc",
                        duration=periods * 2e-3, sensor_noise=sensor_noise, backend=backend)
    sharding = variant_sharding()
    sc = jax.device_put(batched_scenario(ro.default_scenario(cfg), n), sharding)
    f = batching.batched_program(partial(ro.rollout, cfg), sharding, width)
    return lambda: jax.block_until_ready(f(sc)), n * cfg.n_steps


def _seconds(run) -> float:
    t = time.perf_counter()
    run()
    return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batches", type=int, nargs="*", default=[32] if SMOKE else [2048])
    ap.add_argument("--periods", type=int, default=10 if SMOKE else 150,
                    help="control periods of 2 ms per run")
    ap.add_argument("--threads", type=int, default=len(os.sched_getaffinity(0)),
                    help="MuJoCo threads (also timed with twice as many); default: the cores")
    ap.add_argument("--cpu-devices", type=int, default=None,
                    help="XLA CPU devices the JAX batch is sharded over (default: jaxmpc's)")
    ap.add_argument("--repeats", type=int, default=1 if SMOKE else 5)
    ap.add_argument("--no-mujoco", action="store_true")
    ap.add_argument("--widths", type=int, nargs="*", default=[],
                    help="also time the JAX loop with each device's rows in slices of these "
                         "widths (`jaxmpc.core.batching`; 0: one vmap a device, the layout "
                         "before), in the same alternation")
    ap.add_argument("--noise-draws", action="store_true",
                    help="also time the JAX loop drawing (zero) sensor noise each period, "
                         "in the same alternation (the loop before LoopConfig.sensor_noise)")
    ap.add_argument("--backends", nargs="*", default=[],
                    help="also time the JAX loop with these plant backends (cpu_kernel: the "
                         "plant step as one C++ kernel), in the same alternation")
    args = ap.parse_args()
    n_dev = split_cpu(args.cpu_devices)
    print(device_line())
    print(f"{args.periods} control periods of 2 ms per run; JAX float32 over {n_dev} XLA CPU "
          f"device(s) (where JAX runs on the CPU); MuJoCo float64, {args.threads} and "
          f"{2 * args.threads} threads; {args.repeats} alternating rounds, medians")
    rows = []
    for n in args.batches:
        j_run, work = jax_runner(n, args.periods)
        t = time.perf_counter()
        j_run()
        first = time.perf_counter() - t
        drawn = {}  # label -> the other JAX loops, timed in the same alternation
        if args.noise_draws:
            drawn["drawing zero noise"] = jax_runner(n, args.periods, sensor_noise=True)[0]
        for w in args.widths:
            label = f"in slices of {w}" if w else "one vmap a device"
            drawn[label] = jax_runner(n, args.periods, width=w or None)[0]
        for b in args.backends:
            drawn[f"backend {b}"] = jax_runner(n, args.periods, backend=b)[0]
        for run in drawn.values():
            run()  # compile
        mujoco = {} if args.no_mujoco else {
            k: mujoco_runner(n, args.periods, k) for k in (args.threads, 2 * args.threads)}
        for run, _, _ in mujoco.values():
            run()  # warm-up
        times = {"jax": [], **{k: [] for k in drawn}, **{k: [] for k in mujoco}}
        for _ in range(args.repeats):
            times["jax"].append(_seconds(j_run))
            for k, run in drawn.items():
                times[k].append(_seconds(run))
            for k, (run, _, _) in mujoco.items():
                times[k].append(_seconds(run))
        for _, _, close in mujoco.values():
            close()
        j = work / float(np.median(times["jax"]))
        rates = {k: n * args.periods / float(np.median(times[k])) for k in mujoco}
        best = max(rates, key=rates.get) if rates else None
        m = rates[best] if best else float("nan")
        sub = mujoco[best][1] if best else 0
        extra = {k: work / float(np.median(times[k])) for k in drawn}
        rows.append((n, j, first, m, best, sub, extra))
        print(f"  batch {n}: jax {j:.3e} v-steps/s"
              + "".join(f" ({r:.3e} {k})" for k, r in extra.items()) + ", mujoco "
              + ", ".join(f"{r:.3e} ({k} threads)" for k, r in rates.items()) + " periods/s",
              flush=True)
    print()
    print(f"{'batch':>7} {'JAX closed loop':>16} {'MuJoCo C plant':>15} {'ratio':>6} "
          f"{'JAX first call [s]':>19}")
    print(f"{'':>7} {'[v-steps/s]':>16} {'[periods/s]':>15}")
    for n, j, first, m, best, sub, extra in rows:
        print(f"{n:>7} {j:>16.3e} {m:>15.3e} {j / m:>6.1f} {first:>19.1f}")
        for k, r in extra.items():
            print(f"{'':>7} {r:>16.3e} {'':>15} {r / m:>6.1f}   (JAX {k})")
    if rows and rows[0][5]:
        print(f"(MuJoCo: RK4, {rows[0][5]} steps of {2 / rows[0][5]:g} ms per period, "
              f"mujoco.rollout, the faster thread count; JAX: {n_dev} device(s), each "
              f"device's rows in slices of {batching.default_width()} (None: one vmap))")


if __name__ == "__main__":
    main()
