"""Open-loop plant throughput: the jitted, vmapped JAX plants against plain NumPy.

For both plants, one `step` per control period (dt = 2 ms, the default
substeps), a batch of variants that differ in their mass (and start state), a
`lax.scan` over `--steps` control steps inside one jitted call. The same
dynamics are written out in plain NumPy, vectorised over the batch with array
broadcasting (the pendulum's RK4; the cable robot's RK-Munthe-Kaas RK4 with
analytic Kdot and a batched `np.linalg.solve`), and, at small batch sizes, also
run as a per-variant Python loop over that NumPy code. Before timing, the NumPy
step is checked against the JAX step over a few steps.

Prints variant-steps per second for each implementation and the JAX/NumPy
speed-up. Times are medians of repeats after a warm-up (compile excluded and
reported separately); a run longer than 4 s counts once. NumPy at large batches
runs fewer steps (steps/s is what is compared); the column `np steps` says how
many.

Threads: XLA:CPU spreads each fused loop over the cores. On a loaded 2-core
machine that made the robot 3x slower at batch 256 than one pinned thread
(XLA_FLAGS="--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
taskset -c 0 python benchmarks/plant_throughput.py ...); compare both when the
numbers matter.

Usage:
  python benchmarks/plant_throughput.py                       # float32, CPU sizes
  python benchmarks/plant_throughput.py --x64                 # float64
  python benchmarks/plant_throughput.py --batches 1 256 --steps 10
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxmpc import cable_robot, pendulum

DT = 2e-3


# ----------------------------------------------------------------- NumPy plants


class NumpyPendulum:
    """Pendulum RK4 (jaxmpc.pendulum.step) in NumPy, batched over variants.

    State (q, qd), each (B,) [rad, rad/s]; mass (B,) [kg]; torque (B,) [N m].
    """

    def __init__(self, p, mass, dtype):
        f = lambda x: np.asarray(x, dtype)  # noqa: E731
        self.mass = f(mass)
        self.g, self.lc, self.V = f(p.gravity), f(p.com_distance), f(p.viscous_friction)
        self.Fc, self.vc = f(p.coulomb_friction), f(p.coulomb_velocity_scale)
        self.J = f(p.inertia_pivot + p.rotor_inertia)
        self.substeps = p.substeps
        self.dtype = dtype

    def accel(self, q, qd, tau):
        return (tau - self.V * qd - self.mass * self.g * self.lc * np.sin(q)
                - self.Fc * np.tanh(qd / self.vc)) / self.J

    def step(self, q, qd, tau, dt):
        h = self.dtype(dt / self.substeps)
        for _ in range(self.substeps):
            k1q, k1v = qd, self.accel(q, qd, tau)
            k2q, k2v = qd + h / 2 * k1v, self.accel(q + h / 2 * k1q, qd + h / 2 * k1v, tau)
            k3q, k3v = qd + h / 2 * k2v, self.accel(q + h / 2 * k2q, qd + h / 2 * k2v, tau)
            k4q, k4v = qd + h * k3v, self.accel(q + h * k3q, qd + h * k3v, tau)
            q = q + h * (k1q + 2 * k2q + 2 * k3q + k4q) / 6
            qd = qd + h * (k1v + 2 * k2v + 2 * k3v + k4v) / 6
        return q, qd

    def rollout(self, state, tau, n_steps, dt=DT):
        q, qd = state
        for _ in range(n_steps):
            q, qd = self.step(q, qd, tau, dt)
        return q, qd

    def select(self, i):
        """The variant i as a batch of one (for the per-variant loop)."""
        sub = object.__new__(NumpyPendulum)
        sub.__dict__.update(self.__dict__)
        sub.mass = self.mass[i:i + 1]
        return sub


def _quat_mul(a, b):
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw],
                    axis=-1)


def _quat_exp(phi):
    a2 = np.sum(phi * phi, axis=-1, keepdims=True)
    small = a2 < 1e-8
    a = np.sqrt(np.where(small, 1.0, a2))
    half_sinc = np.where(small, 0.5 - a2 / 48.0, np.sin(a / 2) / a)
    cos_half = np.where(small, 1.0 - a2 / 8.0, np.cos(a / 2))
    return np.concatenate([cos_half, half_sinc * phi], axis=-1).astype(phi.dtype)


def _quat_to_rot(q):
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


class NumpyCableRobot:
    """Cable-robot plant (jaxmpc.cable_robot.step) in NumPy, batched over variants.

    Rigid-body Newton-Euler with reflected pulley inertia and viscous friction,
    the gyroscopic term, RK4 in the Lie algebra (q = exp(phi) q0, dexp^-1 to
    third order), renormalised quaternion; Kdot xdot written out analytically.
    State (c (B,3), q (B,4), v (B,3), w (B,3)); mass (B,); torque (B,6).
    """

    def __init__(self, p, mass, dtype):
        f = lambda x: np.asarray(x, dtype)  # noqa: E731
        self.mass = f(mass)
        self.b, self.a_local, self.I = f(p.b), f(p.a_local), f(p.inertia_diag)
        self.r, self.Ip, self.Kv, self.g = (f(p.pulley_radius), f(p.pulley_inertia),
                                            f(p.viscous_friction), f(p.gravity))
        self.gyroscopic = p.gyroscopic
        self.substeps = p.substeps
        self.dtype = dtype

    def select(self, i):
        sub = object.__new__(NumpyCableRobot)
        sub.__dict__.update(self.__dict__)
        sub.mass = self.mass[i:i + 1]
        return sub

    def accelerations(self, c, q, v, w, tau):
        """Cartesian accelerations (B, 6) of the plant."""
        R = _quat_to_rot(q)                                          # (B, 3, 3)
        ra = np.einsum("ik,bjk->bij", self.a_local, R)               # R a'_i, (B, 6, 3)
        cv = c[:, None, :] + ra - self.b                             # cable vectors
        rho = np.sqrt(np.sum(cv * cv, axis=-1))                      # (B, 6)
        A = np.concatenate([cv, np.cross(ra, cv)], axis=-1)          # (B, 6, 6)
        rr = self.r * rho
        K = A / rr[..., None]
        # d/dt along the twist: ra' = w x ra, v_i' = cdot + w x ra.
        ra_dot = np.cross(w[:, None, :], ra)
        cv_dot = v[:, None, :] + ra_dot
        rho_dot = np.sum(cv * cv_dot, axis=-1) / rho
        A_dot = np.concatenate([cv_dot, np.cross(ra_dot, cv) + np.cross(ra, cv_dot)], axis=-1)
        K_dot = A_dot / rr[..., None] - A * (rho_dot / (rr * rho))[..., None]
        twist = np.concatenate([v, w], axis=-1)
        kdot_xdot = np.einsum("bij,bj->bi", K_dot, twist)
        Iw = np.einsum("bij,j,bkj->bik", R, self.I, R)               # R diag(I) R^T
        Kt = np.swapaxes(K, 1, 2)
        Mc = self.Ip * np.einsum("bji,bjk->bik", K, K)
        Mc[:, 0, 0] += self.mass
        Mc[:, 1, 1] += self.mass
        Mc[:, 2, 2] += self.mass
        Mc[:, 3:, 3:] += Iw
        gyro = np.cross(w, np.einsum("bij,bj->bi", Iw, w)) * self.gyroscopic
        joint = tau - self.Kv * np.einsum("bij,bj->bi", K, twist) - self.Ip * kdot_xdot
        wrench = np.einsum("bij,bj->bi", Kt, joint)
        wrench[:, 3:] -= gyro
        wrench[:, 2] -= self.mass * self.g
        return np.linalg.solve(Mc, wrench[..., None])[..., 0]

    def substep(self, c, q, v, w, tau, h):
        def f(c_, phi, v_, w_):
            qq = _quat_mul(_quat_exp(phi), q)
            xdd = self.accelerations(c_, qq, v_, w_, tau)
            cwc = np.cross(phi, w_)
            return v_, w_ - 0.5 * cwc + np.cross(phi, cwc) / 12.0, xdd[:, :3], xdd[:, 3:]

        y0 = (c, np.zeros_like(c), v, w)
        k1 = f(*y0)
        k2 = f(*(y + h / 2 * k for y, k in zip(y0, k1)))
        k3 = f(*(y + h / 2 * k for y, k in zip(y0, k2)))
        k4 = f(*(y + h * k for y, k in zip(y0, k3)))
        c, phi, v, w = (y + h * (a + 2 * b + 2 * cc + d) / 6
                        for y, a, b, cc, d in zip(y0, k1, k2, k3, k4))
        qn = _quat_mul(_quat_exp(phi), q)
        return c, qn / np.sqrt(np.sum(qn * qn, axis=-1, keepdims=True)), v, w

    def step(self, state, tau, dt):
        h = self.dtype(dt / self.substeps)
        for _ in range(self.substeps):
            state = self.substep(*state, tau, h)
        return state

    def rollout(self, state, tau, n_steps, dt=DT):
        for _ in range(n_steps):
            state = self.step(state, tau, dt)
        return state


# ------------------------------------------------------------------ benchmark


def _median(f, repeats, long_s=4.0):
    """Median wall time of f() over `repeats` calls; a call longer than `long_s`
    is not repeated (at the largest batches one call is already a steady state)."""
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        f()
        times.append(time.perf_counter() - t)
        if times[-1] > long_s:
            break
    return float(np.median(times))


def _setup(plant, n, dtype):
    """Per-variant masses, start states and torques; (jax_args, numpy_args, numpy model)."""
    rng = np.random.default_rng(n)
    if plant == "pendulum":
        p = pendulum.default_params()
        mass = p.mass * (1 + rng.uniform(-0.2, 0.2, n))
        q0 = rng.uniform(-1.0, 1.0, n)
        qd0 = rng.uniform(-2.0, 2.0, n)
        tau = rng.uniform(-0.1, 0.1, n)
        jax_args = (jnp.asarray(mass, dtype),
                    pendulum.PendulumState(jnp.asarray(q0[:, None], dtype),
                                           jnp.asarray(qd0[:, None], dtype)),
                    jnp.asarray(tau[:, None], dtype))
        return p, jax_args, ((q0.astype(dtype), qd0.astype(dtype)), tau.astype(dtype)), \
            NumpyPendulum(p, mass, dtype)
    p = cable_robot.default_params()
    mass = p.mass * (1 + rng.uniform(-0.2, 0.2, n))
    c0 = np.column_stack([rng.uniform(-0.05, 0.05, (n, 2)), rng.uniform(0.6, 1.0, n)])
    phi = rng.uniform(-0.05, 0.05, (n, 3))
    q0 = _quat_exp(phi)
    v0 = rng.normal(scale=0.05, size=(n, 3))
    w0 = rng.normal(scale=0.2, size=(n, 3))
    # The holding torque of each variant (computed once, outside the timings), perturbed.
    hold = jax.jit(jax.vmap(lambda m, c, q: cable_robot.bias(
        dataclasses.replace(p, mass=m), c, q, jnp.zeros(6, c.dtype))))
    tau = np.asarray(hold(jnp.asarray(mass, dtype), jnp.asarray(c0, dtype), jnp.asarray(q0, dtype)))
    tau = tau * (1 + rng.uniform(-0.02, 0.02, (n, 6)))
    state = tuple(x.astype(dtype) for x in (c0, q0, v0, w0))
    jax_args = (jnp.asarray(mass, dtype), cable_robot.CableRobotState(*map(jnp.asarray, state)),
                jnp.asarray(tau, dtype))
    return p, jax_args, (state, tau.astype(dtype)), NumpyCableRobot(p, mass, dtype)


def _jax_rollout(plant, p, n_steps):
    mod = pendulum if plant == "pendulum" else cable_robot
    pc = jax.tree_util.tree_map(lambda x: x.astype(jnp.result_type(float)), p)

    def one(m, s, tau):
        pm = dataclasses.replace(pc, mass=m)
        return jax.lax.scan(lambda s, _: (mod.step(pm, s, tau, DT), None), s, None,
                            length=n_steps)[0]

    return jax.jit(jax.vmap(one))


def _leaves(state):
    return [np.asarray(x).reshape(len(x), -1) for x in state]


def check_agreement(plant, dtype, n=8, n_steps=5):
    """NumPy and JAX agree over a few steps (measured: float32 ~4e-7, float64 ~5e-16 relative)."""
    p, jax_args, (np_state, np_tau), model = _setup(plant, n, dtype)
    out_jax = _jax_rollout(plant, p, n_steps)(*jax_args)
    out_np = model.rollout(np_state, np_tau, n_steps)
    tol = 2e-5 if dtype == np.float32 else 1e-12
    for a, b in zip(_leaves(out_jax), _leaves(out_np)):
        np.testing.assert_allclose(a, b, rtol=tol, atol=tol * np.max(np.abs(b)))
    return True


def bench(plant, n, n_steps, dtype, np_budget_s, loop_max, repeats):
    p, jax_args, (np_state, np_tau), model = _setup(plant, n, dtype)
    f = _jax_rollout(plant, p, n_steps)
    t = time.perf_counter()
    compiled = f.lower(*jax_args).compile()
    compile_s = time.perf_counter() - t
    t = time.perf_counter()
    jax.block_until_ready(compiled(*jax_args))  # warm-up (first run, allocations)
    warm = time.perf_counter() - t
    t_jax = warm if warm > 4.0 else _median(lambda: jax.block_until_ready(compiled(*jax_args)),
                                            repeats)

    # NumPy, vectorised: time one step, then run as many steps as fit the budget.
    t = time.perf_counter()
    model.rollout(np_state, np_tau, 1)
    one = time.perf_counter() - t
    np_steps = int(max(1, min(n_steps, np_budget_s / max(one, 1e-9) / repeats)))
    t_np = _median(lambda: model.rollout(np_state, np_tau, np_steps), repeats)

    t_loop = None
    if n <= loop_max:
        subs = [model.select(i) for i in range(n)]
        states = [tuple(x[i:i + 1] for x in np_state) for i in range(n)]

        def loop():
            for i in range(n):
                subs[i].rollout(states[i], np_tau[i:i + 1], np_steps)

        t_loop = _median(loop, repeats)
    return dict(jax=n * n_steps / t_jax, numpy=n * np_steps / t_np,
                loop=None if t_loop is None else n * np_steps / t_loop,
                np_steps=np_steps, compile_s=compile_s)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 16, 256, 4096, 65536])
    ap.add_argument("--steps", type=int, default=20, help="control steps per jitted call")
    ap.add_argument("--x64", action="store_true", help="float64 for JAX and NumPy")
    ap.add_argument("--plants", nargs="+", default=["pendulum", "cable_robot"])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--numpy-budget", type=float, default=1.5,
                    help="seconds per NumPy timing repeat (fewer steps at large batch)")
    ap.add_argument("--loop-max", type=int, default=16,
                    help="largest batch also timed as a per-variant Python loop")
    args = ap.parse_args(argv)
    if args.x64:  # before any array exists
        jax.config.update("jax_enable_x64", True)
    dtype = np.float64 if args.x64 else np.float32

    print(f"jax {jax.__version__} on {jax.devices()[0].device_kind}, "
          f"{os.cpu_count()} CPUs, {np.dtype(dtype).name}, dt = {DT * 1e3:g} ms, "
          f"{args.steps} steps per call, median of {args.repeats}")
    for plant in args.plants:
        check_agreement(plant, dtype)
    print("NumPy and JAX plants agree over 5 steps: OK")
    header = (f"{'plant':<12}{'batch':>7}{'substeps':>9}{'JAX [v-steps/s]':>17}"
              f"{'NumPy vec':>12}{'NumPy loop':>12}{'JAX/NumPy':>11}{'np steps':>10}"
              f"{'compile [s]':>13}")
    print(header)
    print("-" * len(header))
    for plant in args.plants:
        substeps = (pendulum if plant == "pendulum" else cable_robot).default_params().substeps
        for n in args.batches:
            r = bench(plant, n, args.steps, dtype, args.numpy_budget, args.loop_max, args.repeats)
            loop = f"{r['loop']:12.3g}" if r["loop"] is not None else f"{'-':>12}"
            print(f"{plant:<12}{n:>7}{substeps:>9}{r['jax']:>17.3g}{r['numpy']:>12.3g}{loop}"
                  f"{r['jax'] / r['numpy']:>10.1f}x{r['np_steps']:>10}{r['compile_s']:>13.1f}",
                  flush=True)


if __name__ == "__main__":
    sys.exit(main())
