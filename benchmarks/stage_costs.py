"""Per-stage cost of one robot control period (position MPC), vmapped.

Each stage of `jaxmpc.rollout.loop_step` is timed on its own, jitted and
vmapped over a batch of variants (default 2,048) that differ in plant and
model mass and in their state, on JAX's default device:

  encoder   plant joints (IK + K xdot), quantisation, backward difference
  FK        forward kinematics (Newton, cfg.fk_iterations), warm start 1 mm off
  terms     model terms (M, h_N) at the FK pose
  law       the position-MPC update (disturbance, law (30), clip, model prediction)
  plant     one plant step of T_s (RK4 x substeps)
  tensions  the cable tensions the rollout records every step (min tension)
  ----
  loop_step the whole control period, and the rollout's per-step cost

Each timed call runs the stage `--inner` times in a `fori_loop` whose input
moves with the loop index (so nothing is hoisted), median of `--repeats`
calls. Prints us per variant-step, evaluations per second and the share of
the sum of stages.

Usage:
  python benchmarks/stage_costs.py                        # batch 2048, float32
  python benchmarks/stage_costs.py --batch 65536          # GPU
  JAXMPC_SMOKE=1 JAX_PLATFORMS=cpu python benchmarks/stage_costs.py   # smoke test
"""

from __future__ import annotations

import argparse
import sys
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))

from _bench import SMOKE, batched_scenario, device_line, median_time  # noqa: E402

from jaxmpc import cable_robot, control, sensors  # noqa: E402
from jaxmpc import rollout as ro  # noqa: E402


def _inputs(cfg: ro.LoopConfig, sc: ro.Scenario, seed: int = 1):
    """Per-variant inputs of every stage (leading axis n), built untimed."""
    n = sc.model.mass.shape[0]
    rng = np.random.default_rng(seed)
    dt = sc.model.mass.dtype
    plant = ro.plant_functions(cfg)
    dpos = jnp.asarray(rng.uniform(-0.01, 0.01, (n, 3)), dt)
    vel = jnp.asarray(rng.uniform(-0.3, 0.3, (n, 3)), dt)
    omega = jnp.asarray(rng.uniform(-0.05, 0.05, (n, 3)), dt)

    def one(s, dp, v, w):
        st = plant.initial_state(s.plant, s.reference)
        st = st._replace(position=st.position + dp, velocity=v, angular_velocity=w) \
            if cfg.backend == "jax" else st
        ctrl = ro.build_controller(cfg, s)
        loop = ro.initial_loop_state(cfg, s, plant, ctrl)
        theta, qd = plant.joints(s.plant, st)
        guess = (st.position + 1e-3, loop.pose[1]) if cfg.backend == "jax" else loop.pose
        ref = ro.joint_reference(cfg, s.model, s.reference)
        target = ro.target_at(cfg, ref, 100)
        u = ro.holding_current(cfg, s.plant, s.reference) * jnp.ones(6, dt)
        pos, quat, _ = cable_robot.forward_kinematics(s.model, theta, guess[0], guess[1],
                                                      cfg.fk_iterations)
        M, h = cable_robot.terms(s.model, pos, quat, qd)
        obs = control.Observation(theta, qd, M, h)
        return dict(state=st, loop=loop._replace(plant=st, pose=guess), theta=theta, qd=qd,
                    guess=guess, pose=(pos, quat), obs=obs, target=target,
                    torque=u * s.plant.torque_constant, ctrl=loop.ctrl)

    return jax.jit(jax.vmap(one))(sc, dpos, vel, omega)


def _stages(cfg: ro.LoopConfig):
    """name -> f(scenario, inputs, eps) -> pytree, for one variant; eps shifts the input."""
    plant = ro.plant_functions(cfg)

    def encoder(s, x, eps):
        st = x["state"]._replace(position=x["state"].position + eps)
        theta, theta_dot = plant.joints(s.plant, st)
        reading = sensors.read(theta, s.sensor.counts_per_rev, quantized=cfg.quantize)
        q, qd, enc = sensors.measure(sensors.init(x["theta"]), reading, cfg.Ts)
        return q, qd, theta_dot

    def fk(s, x, eps):
        return cable_robot.forward_kinematics(s.model, x["theta"] + eps, x["guess"][0],
                                              x["guess"][1], iterations=cfg.fk_iterations)

    def terms(s, x, eps):
        return cable_robot.terms(s.model, x["pose"][0] + eps, x["pose"][1], x["qd"])

    def law(s, x, eps):
        ctrl = ro.build_controller(cfg, s)
        obs = x["obs"]._replace(q=x["obs"].q + eps)
        return ctrl.update(x["ctrl"], obs, x["target"])

    def plant_step(s, x, eps):
        st = x["state"]._replace(position=x["state"].position + eps)
        return plant.step(s.plant, st, x["torque"], cfg.Ts)

    def tensions(s, x, eps):
        st = x["state"]._replace(position=x["state"].position + eps)
        return plant.tensions(s.plant, st, x["torque"])

    def loop_step(s, x, eps):
        ctrl = ro.build_controller(cfg, s)
        loop = x["loop"]
        loop = loop._replace(plant=loop.plant._replace(position=loop.plant.position + eps))
        return ro.loop_step(cfg, s, plant, ctrl, loop, x["target"], None)

    return dict(encoder=encoder, FK=fk, terms=terms, law=law, plant=plant_step,
                tensions=tensions, loop_step=loop_step)


def _timed(f, inner: int):
    """jit(vmap) of f, run `inner` times in a fori_loop; returns the reduction."""

    def one(s, x):
        dt = s.model.mass.dtype

        def body(i, acc):
            out = f(s, x, i.astype(dt) * jnp.asarray(1e-7, dt))
            leaves = jax.tree_util.tree_leaves(out)
            return acc + sum(jnp.sum(leaf.astype(dt)) for leaf in leaves)

        return jax.lax.fori_loop(0, inner, body, jnp.zeros((), dt))

    return jax.jit(jax.vmap(one))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batch", type=int, default=64 if SMOKE else 2048)
    ap.add_argument("--inner", type=int, default=2 if SMOKE else 10)
    ap.add_argument("--repeats", type=int, default=2 if SMOKE else 7)
    ap.add_argument("--steps", type=int, default=10 if SMOKE else 100,
                    help="control periods of the reference rollout")
    ap.add_argument("--x64", action="store_true")
    ap.add_argument("--stages", nargs="*", help="subset of stage names")
    args = ap.parse_args()
    if args.x64:
        jax.config.update("jax_enable_x64", True)
    cfg = ro.LoopConfig(plant="cable_robot", task="position", controller="mpc",
                        duration=args.steps * 2e-3)
    sc = batched_scenario(ro.default_scenario(cfg), args.batch)
    x = _inputs(cfg, sc)
    n = args.batch
    print(device_line())
    print(f"robot position MPC, batch {n}, {'float64' if args.x64 else 'float32'}, "
          f"substeps={ro.default_scenario(cfg).plant.substeps}, fk_iterations={cfg.fk_iterations}, "
          f"{args.inner} evaluations per call, median of {args.repeats}")
    rows = []
    for name, f in _stages(cfg).items():
        if args.stages and name not in args.stages:
            continue
        t, first = median_time(_timed(f, args.inner), sc, x, repeats=args.repeats)
        per = t / (n * args.inner)
        rows.append((name, per, first))
        print(f"  {name}: {per * 1e6:.4g} us/variant-step (first call {first:.1f} s)", flush=True)
    run = jax.jit(jax.vmap(partial(ro.rollout, cfg)))
    t, first = median_time(run, sc, repeats=max(2, args.repeats // 2))
    roll = t / (n * cfg.n_steps)
    total = sum(per for name, per, _ in rows if name != "loop_step")
    print()
    print(f"{'stage':<10} {'us/v-step':>10} {'evals/s':>10} {'share':>7} {'first call [s]':>15}")
    for name, per, first_s in rows:
        share = f"{per / total:7.1%}" if name != "loop_step" and total else " " * 7
        print(f"{name:<10} {per * 1e6:>10.4g} {1 / per:>10.3e} {share} {first_s:>15.1f}")
    print(f"{'sum':<10} {total * 1e6:>10.4g} {1 / total if total else 0:>10.3e}")
    print(f"{'rollout':<10} {roll * 1e6:>10.4g} {1 / roll:>10.3e} {'':>7} {first:>15.1f}"
          f"   (vmap(rollout), {cfg.n_steps} steps, per variant-step)")


if __name__ == "__main__":
    main()
