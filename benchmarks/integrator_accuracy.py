"""Integrator accuracy against cost, for both plants.

Accuracy (float64): the paper's test move is run in closed loop on a
reference plant (RK4 x 16 substeps per 2 ms period) with traces on. Robot
("replay"): its currents are replayed open loop through each candidate plant
from the same start (the suspended robot is damped, so open-loop errors stay
integration errors). Pendulum ("closed"): open loop, the stiff smoothed
Coulomb friction near zero speed makes every replay drift by 1e5 counts, so
each candidate runs the same closed loop instead, encoders unquantised (no
count flips), noise-free. The joint angles are compared with the
reference's at every control period. Errors are in encoder counts (p.encoder_counts_per_rev
counts per 2 pi rad): the max over the move and joints, and at the end.
  robot: position MPC (eq. 30), the 0.95 m quintic, 1.2 s;
  pendulum: velocity MPC (eq. 19), the Fig. 2 velocity steps.
The reference is cross-checked against MuJoCo C (`mj_step`, RK4, the same
timestep T_s / 16, the MJCF of `jaxmpc.plants.mjx`) under the same currents;
for the pendulum on a frictionless copy (MuJoCo's dry friction is a
constraint, not the plant's tanh).

Cost (float32): plant-only throughput, jit(vmap) of 50 steps at --batch
variants, the candidates timed side by side in this process.

Candidates: RK4 x 1, 2, 4, 8 substeps; semi-implicit (symplectic) Euler x 2, 8.

Usage:
  python benchmarks/integrator_accuracy.py
  JAXMPC_SMOKE=1 python benchmarks/integrator_accuracy.py     # short runs
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from functools import partial
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))

from _bench import SMOKE, device_line  # noqa: E402

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402

from jaxmpc import rollout as ro  # noqa: E402

RK4, SIE = 0, 1
CANDIDATES = [("RK4 x 1", RK4, 1), ("RK4 x 2", RK4, 2), ("RK4 x 4", RK4, 4), ("RK4 x 8", RK4, 8),
              ("semi-implicit Euler x 2", SIE, 2), ("semi-implicit Euler x 8", SIE, 8)]
REF_SUBSTEPS = 16
BUDGET_COUNTS = 1e-3  # accuracy budget [encoder counts], see main()


def _cfg(plant: str, duration: float | None) -> ro.LoopConfig:
    if plant == "pendulum":
        return ro.LoopConfig(plant="pendulum", task="velocity", controller="mpc",
                             duration=duration or 10.0, traces=True)
    return ro.LoopConfig(plant="cable_robot", task="position", controller="mpc",
                         duration=duration or 1.2, traces=True)


def _with(p, integrator, substeps):
    return dataclasses.replace(p, integrator=integrator, substeps=substeps)


def reference_currents(cfg: ro.LoopConfig):
    """(scenario of the reference plant, the closed loop's currents (T, n) [A])."""
    sc = ro.default_scenario(cfg)
    sc = sc._replace(plant=_with(sc.plant, RK4, REF_SUBSTEPS))
    m = jax.jit(partial(ro.rollout, cfg))(sc)
    assert not bool(m.diverged)
    return sc, m.traces.u


def replay(cfg: ro.LoopConfig, p, sc: ro.Scenario, currents):
    """Joint angles (T + 1, n) [rad] of plant `p` under the currents, open loop."""
    plant = ro.plant_functions(cfg)
    s0 = (plant.initial_state(p) if cfg.plant == "pendulum"
          else plant.initial_state(p, sc.reference))

    def body(s, u):
        s = plant.step(p, s, p.torque_constant * u, cfg.Ts)
        return s, plant.joints(p, s)[0]

    theta0 = plant.joints(p, s0)[0]
    _, thetas = jax.jit(lambda s, us: jax.lax.scan(body, s, us))(s0, currents)
    return np.concatenate([np.asarray(theta0)[None], np.asarray(thetas)])


def mujoco_replay(cfg: ro.LoopConfig, p, sc: ro.Scenario, currents) -> np.ndarray:
    """The same replay in MuJoCo C (mj_step, RK4, timestep T_s / REF_SUBSTEPS)."""
    import mujoco

    from jaxmpc.plants import mjx as mjx_plants

    torques = np.asarray(currents) * np.asarray(p.torque_constant)
    if cfg.plant == "pendulum":
        mjm, _ = mjx_plants.pendulum_model(p, cfg.Ts, REF_SUBSTEPS, friction_row=False)
        joint = lambda d: d.qpos[:1].copy()  # noqa: E731
    else:
        start = tuple(np.asarray(sc.reference.start, np.float64))
        mjm, _ = mjx_plants.cable_robot_model(p, cfg.Ts, REF_SUBSTEPS, position=start)
        r = np.asarray(p.pulley_radius)
        joint = lambda d: d.ten_length.copy() / r  # noqa: E731
    assert mjm.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    d = mujoco.MjData(mjm)
    mujoco.mj_forward(mjm, d)
    out = [joint(d)]
    for tau in torques:
        d.ctrl[:] = tau
        for _ in range(REF_SUBSTEPS):
            mujoco.mj_step(mjm, d)
        mujoco.mj_forward(mjm, d)
        out.append(joint(d))
    return np.array(out)


def cost(cfg: ro.LoopConfig, p64, batch: int, steps: int, rounds: int) -> dict:
    """Plant-only variant-steps/s (float32) of every candidate, side by side."""
    with jax.enable_x64(False):
        p = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float32), p64)
        sc = ro.default_scenario(cfg)
        plant = ro.plant_functions(cfg)
        masses = jnp.linspace(0.9, 1.1, batch, dtype=jnp.float32) * p.mass
        torque = jnp.asarray(ro.holding_current(cfg, p, sc.reference) * p.torque_constant,
                             jnp.float32)
        fns = {}
        for name, integ, sub in CANDIDATES:
            pc = _with(p, integ, sub)

            def one(m, pc=pc):
                q = dataclasses.replace(pc, mass=m)
                s0 = (plant.initial_state(q) if cfg.plant == "pendulum"
                      else plant.initial_state(q, sc.reference))
                body = lambda s, _: (plant.step(q, s, torque, cfg.Ts), None)  # noqa: E731
                return jax.lax.scan(body, s0, None, length=steps)[0]

            f = jax.jit(jax.vmap(one))
            jax.block_until_ready(f(masses))
            fns[name] = f
        times = {name: [] for name in fns}
        for _ in range(rounds):
            for name, f in fns.items():
                t = time.perf_counter()
                jax.block_until_ready(f(masses))
                times[name].append(time.perf_counter() - t)
        return {name: batch * steps / float(np.median(t)) for name, t in times.items()}


def closed_loop_thetas(cfg: ro.LoopConfig, sc: ro.Scenario, p) -> np.ndarray:
    """Measured (unquantised) joint angles (T, n) [rad] of the closed loop on plant p."""
    cfg = cfg.replace(quantize=False)
    m = jax.jit(partial(ro.rollout, cfg))(sc._replace(plant=p))
    return np.asarray(m.traces.q_meas)


def study(plant: str, args) -> list[str]:
    cfg = _cfg(plant, args.duration)
    closed = plant == "pendulum"
    sc, currents = reference_currents(cfg)
    p = sc.plant
    counts = float(p.encoder_counts_per_rev) / (2 * np.pi)
    ref = closed_loop_thetas(cfg, sc, p) if closed else replay(cfg, p, sc, currents)
    mj = mujoco_replay(cfg, _with(p, RK4, REF_SUBSTEPS), sc, currents) if plant != "pendulum" \
        else None
    if plant == "pendulum":  # frictionless copies for the MuJoCo cross-check
        pf = dataclasses.replace(p, coulomb_friction=jnp.zeros_like(p.coulomb_friction))
        mj = mujoco_replay(cfg, pf, sc, currents)
        ref_cmp = replay(cfg, pf, sc, currents)  # MuJoCo check: open loop, same currents
    else:
        ref_cmp = ref
    mj_err = np.abs(mj - ref_cmp) * counts
    rates = cost(cfg, p, args.batch, args.cost_steps, args.rounds)
    base = rates["RK4 x 2"]
    lines = [f"{plant}: {cfg.task} MPC test move, {cfg.n_steps} periods of {cfg.Ts * 1e3:g} ms, "
             f"{p.encoder_counts_per_rev:.0f} counts/rev; reference RK4 x {REF_SUBSTEPS}; "
             f"{'closed loop, unquantised' if closed else 'open-loop replay of its currents'}",
             f"  reference vs MuJoCo C (mj_step RK4, same timestep"
             f"{', frictionless' if plant == 'pendulum' else ''}): max {mj_err.max():.2e} counts, "
             f"end {mj_err[-1].max():.2e} counts",
             f"  {'integrator':<26} {'max err [counts]':>17} {'end err [counts]':>17} "
             f"{'plant v-steps/s':>16} {'cost vs RK4x2':>14} {'in budget':>10}"]
    for name, integ, sub in CANDIDATES:
        pc = _with(p, integ, sub)
        th = closed_loop_thetas(cfg, sc, pc) if closed else replay(cfg, pc, sc, currents)
        err = np.abs(th - ref) * counts
        ok = "yes" if err.max() <= BUDGET_COUNTS else "no"
        lines.append(f"  {name:<26} {err.max():>17.2e} {err[-1].max():>17.2e} "
                     f"{rates[name]:>16.3e} {base / rates[name]:>14.2f} {ok:>10}")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--plants", nargs="*", default=["cable_robot", "pendulum"])
    ap.add_argument("--duration", type=float, default=0.1 if SMOKE else None)
    ap.add_argument("--batch", type=int, default=64 if SMOKE else 2048)
    ap.add_argument("--cost-steps", type=int, default=5 if SMOKE else 50)
    ap.add_argument("--rounds", type=int, default=1 if SMOKE else 5)
    args = ap.parse_args()
    print(device_line())
    print(f"accuracy budget: {BUDGET_COUNTS:g} encoder count (max over the move): a plant "
          "integration error far below the encoder's resolution cannot change a reading")
    for plant in args.plants:
        for line in study(plant, args):
            print(line, flush=True)


if __name__ == "__main__":
    main()
