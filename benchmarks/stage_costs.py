"""Per-stage cost of one robot control period (position MPC), vmapped.

Each stage of `jaxmpc.rollout.loop_step` is timed on its own, jitted and
vmapped over a batch of variants (default 2,048) that differ in plant and
model mass and in their state, on JAX's default device:

  encoder   plant joints (IK + K xdot), quantisation, backward difference
  FK        forward kinematics (Newton, cfg.fk_iterations), warm start 1 mm off
  terms     model terms (M, h_N) at the FK pose, and the next warm start (the pose
            advanced by its twist over T_s: `cable_robot.model_from_joints` after the FK)
  law       the position-MPC update (disturbance, law (30), clip, model prediction)
  plant     one plant step of T_s (RK4 x substeps)
  tensions  the cable tensions the rollout records every step (min tension)
  ----
  loop_step the whole control period, and the rollout's per-step cost

Each timed call runs the stage `--inner` times in a `fori_loop` whose input
moves with the loop index (so nothing is hoisted), median of `--repeats`
calls. Prints us per variant-step, evaluations per second and the share of
the sum of stages.

`--cost` adds XLA's own count for each stage's compiled executable on this
device (`compiled.cost_analysis()`: flops and bytes accessed, per variant) and,
on a card in CARD_LIMITS, the roofline time max(flops / peak flop/s, bytes /
peak bandwidth) next to the measured time: a stage far above its roofline is
bound by neither (launches, loop overhead, occupancy). XLA counts a loop's body
once, so the plant's RK4 `lax.scan` counts one of its four stages: the plant
and loop_step rows add the other three (RK4_STAGES; on a CPU this equals the
count with the stages unrolled, 3.16e4 flops per variant-step). With `--backend pallas`
XLA counts only the packing around the fused plant kernel, not the kernel (its own
traffic is its inputs and outputs, about 0.5 kB per variant-step).

Usage:
  python benchmarks/stage_costs.py                        # batch 2048, float32
  python benchmarks/stage_costs.py --batch 65536          # GPU
  python benchmarks/stage_costs.py --batch 1000000 --cost --backend pallas   # fused plant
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
            if cfg.backend != "mjx" else st
        ctrl = ro.build_controller(cfg, s)
        loop = ro.initial_loop_state(cfg, s, plant, ctrl)
        theta, qd = plant.joints(s.plant, st)
        guess = (st.position + 1e-3, loop.pose[1]) if cfg.backend != "mjx" else loop.pose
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
        pos, quat = x["pose"][0] + eps, x["pose"][1]
        M, h, xdot = cable_robot.terms(s.model, pos, quat, x["qd"], twist=True)
        return M, h, cable_robot.advance_pose(pos, quat, xdot, cfg.Ts)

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

    return dict(encoder=encoder, FK=fk, terms=terms, law=law, plant=plant_step,
                tensions=tensions, loop_step=loop_step_stage(cfg, plant))


def loop_step_stage(cfg: ro.LoopConfig, plant):
    """The whole control period (`rollout.loop_step` on `plant`, a `Plant`) as a stage
    function f(scenario, inputs, eps) of `_stages`; eps shifts the plant's position."""

    def loop_step(s, x, eps):
        ctrl = ro.build_controller(cfg, s)
        loop = x["loop"]
        loop = loop._replace(plant=loop.plant._replace(position=loop.plant.position + eps))
        return ro.loop_step(cfg, s, plant, ctrl, loop, x["target"], None)

    return loop_step


CARD_LIMITS = {  # device_kind: (fp32 non-tensor flop/s, memory bandwidth B/s), vendor sheets
    "NVIDIA H100 80GB HBM3": (67e12, 3.35e12),
    "NVIDIA H100 PCIe": (51e12, 2.0e12),
    "NVIDIA H200": (67e12, 4.8e12),
}
RK4_STAGES = 4


def _cost(f, sc, x, n: int) -> tuple[float, float]:
    """(flops, bytes accessed) per variant of one evaluation, from XLA's cost analysis."""
    dt = sc.model.mass.dtype
    g = jax.jit(jax.vmap(lambda s, xx: f(s, xx, jnp.zeros((), dt))))
    c = g.lower(sc, x).compile().cost_analysis()
    c = (c[0] if isinstance(c, (list, tuple)) else c) or {}
    return float(c.get("flops", np.nan)) / n, float(c.get("bytes accessed", np.nan)) / n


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
    ap.add_argument("--backend", default="jax",
                    help="jax, or pallas (the fused plant step, `jaxmpc.plants.cable_pallas`)")
    ap.add_argument("--stages", nargs="*", help="subset of stage names")
    ap.add_argument("--cost", action="store_true",
                    help="XLA's flops and bytes per stage, and the card's roofline time")
    args = ap.parse_args()
    if args.x64:
        jax.config.update("jax_enable_x64", True)
    cfg = ro.LoopConfig(plant="cable_robot", task="position", controller="mpc",
                        duration=args.steps * 2e-3, backend=args.backend)
    sc = batched_scenario(ro.default_scenario(cfg), args.batch)
    x = _inputs(cfg, sc)
    n = args.batch
    print(device_line())
    print(f"robot position MPC ({args.backend}), batch {n}, "
          f"{'float64' if args.x64 else 'float32'}, "
          f"substeps={ro.default_scenario(cfg).plant.substeps}, fk_iterations={cfg.fk_iterations}, "
          f"{args.inner} evaluations per call, median of {args.repeats}")
    rows = []
    plant_once = None  # the plant's cost with its RK4 scan body counted once
    for name, f in _stages(cfg).items():
        if args.stages and name not in args.stages:
            continue
        t, first = median_time(_timed(f, args.inner), sc, x, repeats=args.repeats)
        per = t / (n * args.inner)
        cost = _cost(f, sc, x, n) if args.cost else (np.nan, np.nan)
        # Its RK4 scan body, counted once, runs 4 times; the fused kernel ("pallas") is
        # not counted at all (XLA sees only the packing around it).
        if args.cost and name == "plant" and args.backend != "pallas":
            plant_once = cost
            cost = (cost[0] * RK4_STAGES, cost[1] * RK4_STAGES)
        if args.cost and name == "loop_step" and plant_once is not None:
            cost = tuple(c + (RK4_STAGES - 1) * o for c, o in zip(cost, plant_once))
        rows.append((name, per, first, cost))
        print(f"  {name}: {per * 1e6:.4g} us/variant-step (first call {first:.1f} s)"
              + (f"; XLA: {cost[0]:.3g} flops, {cost[1]:.3g} bytes per variant" if args.cost
                 else ""), flush=True)
    run = jax.jit(jax.vmap(partial(ro.rollout, cfg)))
    t, first = median_time(run, sc, repeats=max(2, args.repeats // 2))
    roll = t / (n * cfg.n_steps)
    total = sum(per for name, per, _, _ in rows if name != "loop_step")
    limits = CARD_LIMITS.get(jax.devices()[0].device_kind)
    print()
    head = f"{'stage':<10} {'us/v-step':>10} {'evals/s':>10} {'share':>7} {'first call [s]':>15}"
    if args.cost:
        head += f" {'flops/var':>10} {'bytes/var':>10} {'roofline us':>12} {'x roofline':>11}"
    print(head)
    for name, per, first_s, (flops, nbytes) in rows:
        share = f"{per / total:7.1%}" if name != "loop_step" and total else " " * 7
        line = f"{name:<10} {per * 1e6:>10.4g} {1 / per:>10.3e} {share} {first_s:>15.1f}"
        if args.cost:
            roof = max(flops / limits[0], nbytes / limits[1]) if limits else np.nan
            line += f" {flops:>10.3g} {nbytes:>10.3g} {roof * 1e6:>12.3g} {per / roof:>11.1f}"
        print(line)
    print(f"{'sum':<10} {total * 1e6:>10.4g} {1 / total if total else 0:>10.3e}")
    print(f"{'rollout':<10} {roll * 1e6:>10.4g} {1 / roll:>10.3e} {'':>7} {first:>15.1f}"
          f"   (vmap(rollout), {cfg.n_steps} steps, per variant-step)")
    if args.cost:
        print(f"(card limits {limits if limits else 'unknown for this device'}: fp32 flop/s, "
              f"bytes/s; XLA counts a loop body once: the plant's RK4 stage is counted "
              f"{RK4_STAGES} times in the plant and loop_step rows)")


if __name__ == "__main__":
    main()
