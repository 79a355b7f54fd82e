"""Robot closed loop in JAX against MuJoCo C's open-loop plant, one process.

JAX: `jit(vmap(rollout))` of the cable robot under position MPC (encoder, FK,
model terms, law (30), RK4 x substeps plant, metrics), float32, a batch of
variants (plant and model mass +-10 %, Hp 4..24), on JAX's default device.

MuJoCo C: `mujoco.rollout.rollout` of the exported robot MJCF
(`jaxmpc.plants.mjx.cable_robot_model`: RK4, timestep T_s / substeps = 1 ms,
torque control at the holding torque, float64 as MuJoCo always is), the same
batch of initial states, `--threads` MjData (threads), plant only (no
controller at all). Its rate is counted in control periods (2 MuJoCo steps).

Both run the same integrator work per control period (RK4, 2 x 1 ms), so the
ratio is "closed loop in JAX" per "plant alone in C". The XLA:CPU thread
count is whatever the process has (all visible cores unless XLA_FLAGS says
otherwise); give MuJoCo the same number (--threads, default os.cpu_count()).

Usage:
  python benchmarks/closed_loop_vs_mujoco.py                  # batch 2048, 0.3 s
  python benchmarks/closed_loop_vs_mujoco.py --batches 256 2048 16384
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

from _bench import SMOKE, batched_scenario, device_line, median_time  # noqa: E402

from jaxmpc import rollout as ro  # noqa: E402


def mujoco_rate(n: int, periods: int, threads: int, repeats: int) -> tuple[float, int]:
    """MuJoCo C control periods per second (plant only) and its substeps."""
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
    runs = []
    with mjr.Rollout(nthread=threads) as pool:
        for i in range(repeats + 1):
            t = time.perf_counter()
            pool.rollout([mjm], data, states, ctrl, nstep=nstep, state=out)
            if i:
                runs.append(time.perf_counter() - t)
    assert np.all(np.isfinite(out[:, -1]))
    return n * periods / float(np.median(runs)), substeps


def jax_rate(n: int, periods: int, repeats: int) -> tuple[float, float]:
    """JAX closed-loop variant-steps per second and the first call's seconds."""
    cfg = ro.LoopConfig(plant="cable_robot", task="position", controller="mpc",
                        duration=periods * 2e-3)
    sc = batched_scenario(ro.default_scenario(cfg), n)
    run = jax.jit(jax.vmap(partial(ro.rollout, cfg)))
    t, first = median_time(run, sc, repeats=repeats)
    return n * cfg.n_steps / t, first


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batches", type=int, nargs="*", default=[32] if SMOKE else [2048])
    ap.add_argument("--periods", type=int, default=10 if SMOKE else 150,
                    help="control periods of 2 ms per run")
    ap.add_argument("--threads", type=int, default=os.cpu_count())
    ap.add_argument("--repeats", type=int, default=1 if SMOKE else 3)
    ap.add_argument("--no-mujoco", action="store_true")
    args = ap.parse_args()
    print(device_line())
    print(f"{args.periods} control periods of 2 ms per run; MuJoCo threads {args.threads}; "
          "JAX float32, MuJoCo float64")
    rows = []
    for n in args.batches:
        j, first = jax_rate(n, args.periods, args.repeats)
        m, sub = (float("nan"), 0) if args.no_mujoco else mujoco_rate(n, args.periods,
                                                                        args.threads, args.repeats)
        rows.append((n, j, first, m, sub))
        print(f"  batch {n}: jax {j:.3e} v-steps/s, mujoco {m:.3e} periods/s", flush=True)
    print()
    print(f"{'batch':>7} {'JAX closed loop':>16} {'MuJoCo C plant':>15} {'ratio':>6} "
          f"{'JAX first call [s]':>19}")
    print(f"{'':>7} {'[v-steps/s]':>16} {'[periods/s]':>15}")
    for n, j, first, m, sub in rows:
        print(f"{n:>7} {j:>16.3e} {m:>15.3e} {j / m:>6.1f} {first:>19.1f}")
    if rows and rows[0][4]:
        print(f"(MuJoCo: RK4, {rows[0][4]} steps of {2 / rows[0][4]:g} ms per period, "
              f"{args.threads} threads, mujoco.rollout)")


if __name__ == "__main__":
    main()
