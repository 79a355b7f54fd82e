"""The robot's position-MPC closed loop in plain NumPy, vectorised over variants.

The baseline for `sweep_throughput.py`: the same per-step work as
`jaxmpc.rollout` with `LoopConfig(plant="cable_robot", task="position")`:
encoder quantisation and backward-difference velocity, 3 warm-started Newton
iterations of forward kinematics, the model terms (52)-(55) with Kdot written
out analytically, law (30) with the one-step-prediction d, the current limit,
the RK4/RKMK plant (from plant_throughput.py) and the cable tensions.
NumPy arrays carry the batch on their leading axis; there is no per-variant
Python loop. Every array is in the requested dtype (float32 or float64), so
the baseline runs at the JAX run's precision; `simulate(..., record=True)`
returns the per-step angles and currents for the equality check against
`jaxmpc.rollout` (sweep_throughput.py).
"""

from __future__ import annotations

import time

import numpy as np

from plant_throughput import NumpyCableRobot, _quat_exp, _quat_mul, _quat_to_rot


def _kinematics(robot: NumpyCableRobot, a_local, b, c, q):
    R = _quat_to_rot(q)
    ra = np.einsum("ik,bjk->bij", a_local, R)
    cv = c[:, None, :] + ra - b
    rho = np.sqrt(np.sum(cv * cv, axis=-1))
    A = np.concatenate([cv, np.cross(ra, cv)], axis=-1)
    return R, ra, cv, rho, A


def forward_kinematics(robot, theta, c, q, iterations=3):
    for _ in range(iterations):
        _, _, _, rho, A = _kinematics(robot, robot.a_local, robot.b, c, q)
        err = rho / robot.r - theta
        dx = -np.linalg.solve(A, (robot.r * rho * err)[..., None])[..., 0]
        c = c + dx[:, :3]
        q = _quat_mul(_quat_exp(dx[:, 3:]), q)
        q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return c, q


def terms(robot, mass, c, q, theta_dot):
    """(M (B,6,6), h_N (B,6)) of eqs. (52)-(55) and the twist J theta_dot (B,6), in
    robot.dtype."""
    dt = robot.dtype
    R, ra, cv, rho, A = _kinematics(robot, robot.a_local, robot.b, c, q)
    rr = robot.r * rho
    J = np.linalg.solve(A, np.eye(6, dtype=dt)[None] * rr[:, None, :])
    twist = np.einsum("bij,bj->bi", J, theta_dot)
    w = twist[:, 3:]
    ra_dot = np.cross(w[:, None, :], ra)
    cv_dot = twist[:, None, :3] + ra_dot
    rho_dot = np.sum(cv * cv_dot, axis=-1) / rho
    A_dot = np.concatenate([cv_dot, np.cross(ra_dot, cv) + np.cross(ra, cv_dot)], axis=-1)
    K = A / rr[..., None]
    K_dot = A_dot / rr[..., None] - A * (rho_dot / (rr * rho))[..., None]
    jdot_thetadot = -np.einsum("bij,bj->bi", J, np.einsum("bij,bj->bi", K_dot, twist))
    Me = np.zeros((len(c), 6, 6), dt)
    Me[:, [0, 1, 2], [0, 1, 2]] = mass[:, None]
    Me[:, 3:, 3:] = np.einsum("bij,j,bkj->bik", R, robot.I, R)
    JtMe = np.einsum("bji,bjk->bik", J, Me)
    M = np.einsum("bij,bjk->bik", JtMe, J) + robot.Ip * np.eye(6, dtype=dt)
    wg = np.zeros(6, dt)
    wg[2] = robot.g
    h = np.einsum("bij,bj->bi", JtMe, jdot_thetadot + wg) + robot.Kv * theta_dot
    del K
    return M, h, twist


def advance_pose(c, q, twist, Ts):
    """The next period's FK warm start, as `cable_robot.advance_pose`: the pose moved by its
    twist over Ts (position + Ts cdot, exp(Ts omega) q renormalised)."""
    q = _quat_mul(_quat_exp(Ts * twist[:, 3:]), q)
    return c + Ts * twist[:, :3], q / np.linalg.norm(q, axis=-1, keepdims=True)


def simulate(cfg, base, hp, model_mass, n_steps: int, dtype=np.float64, record: bool = False):
    """The closed loop for len(hp) variants: H_p (B,) and the model's mass (B,) [kg].

    Returns (variant-steps per second, None or dict(theta (T, B, 6), u (T, B, 6))
    with theta the true pulley angles at t_k and u the current applied over
    [t_k, t_k+1], as in `jaxmpc.rollout` Traces.y and Traces.u).
    """
    import jax

    from jaxmpc import references

    dt = np.dtype(dtype).type
    n = len(hp)
    hp = np.asarray(hp, dt)
    p = jax.tree_util.tree_map(np.asarray, base.plant)
    mass = np.asarray(model_mass, dt)
    robot = NumpyCableRobot(p, np.full(n, float(p.mass), dt), dt)
    ref = references.robot_joint_reference(base.model, base.reference, n_steps + 2, cfg.Ts)
    ref_pos = np.asarray(ref.pos, dt)
    Ts, Kt, umax = dt(cfg.Ts), dt(p.torque_constant), dt(p.current_limit)
    quantum = dt(2 * np.pi / float(base.sensor.counts_per_rev))
    c = np.tile(np.asarray(base.reference.start, dt), (n, 1))
    q = np.tile(np.asarray([1.0, 0.0, 0.0, 0.0], dt), (n, 1))
    v, w = np.zeros((n, 3), dt), np.zeros((n, 3), dt)
    est_c, est_q = c.copy(), q.copy()
    _, _, _, rho0, _ = _kinematics(robot, robot.a_local, robot.b, c, q)
    last = np.round(rho0 / robot.r / quantum) * quantum   # the first reading: at rest
    y_pred = last.copy()
    P1 = (3 * hp**2 + 3 * hp - 1) / 5
    P2 = 3 * hp * (hp + 1) / (2 * (2 * hp + 1))
    P3 = 1 - P2
    rec_theta, rec_u = [], []
    t0 = time.perf_counter()
    for k in range(n_steps):
        _, _, _, rho, A = _kinematics(robot, robot.a_local, robot.b, c, q)
        theta = rho / robot.r
        reading = np.round(theta / quantum) * quantum
        qd_m = (reading - last) / Ts
        last = reading
        est_c, est_q = forward_kinematics(robot, reading, est_c, est_q, cfg.fk_iterations)
        M, h, twist = terms(robot, mass, est_c, est_q, qd_m)
        next_c, next_q = advance_pose(est_c, est_q, twist, Ts)  # as model_from_joints
        d = reading - y_pred
        r, dr = ref_pos[k + 1], ref_pos[k + 1] - ref_pos[k]
        e = P2[:, None] * qd_m * Ts + reading - r + P3[:, None] * dr + d
        u = (h - 2 * np.einsum("bij,bj->bi", M, e) / (P1[:, None] * Ts**2)) / Kt
        u = np.clip(u, -umax, umax)
        a = np.linalg.solve(M, (Kt * u - h)[..., None])[..., 0]
        y_pred = reading + qd_m * Ts + 0.5 * a * Ts**2
        torque = Kt * u
        xdd = robot.accelerations(c, q, v, w, torque)         # for the cable tensions
        del xdd
        if record:
            rec_theta.append(theta)
            rec_u.append(u)
        c, q, v, w = robot.step((c, q, v, w), torque, cfg.Ts)
        est_c, est_q = next_c, next_q
    rate = n * n_steps / (time.perf_counter() - t0)
    if u.dtype != np.dtype(dtype) or c.dtype != np.dtype(dtype):
        raise TypeError(f"NumPy loop promoted to {u.dtype} / {c.dtype}; asked for {dtype}")
    out = dict(theta=np.stack(rec_theta), u=np.stack(rec_u)) if record else None
    return rate, out


def variant_values(n: int, mass: float, seed: int = 0):
    """The benchmark's n variants: H_p in 4..24 and +-20 % model mass error
    (the same draws as sweep_throughput._batch)."""
    rng = np.random.default_rng(seed)
    hp = rng.integers(4, 25, n).astype(np.float64)
    return hp, mass * (1 + rng.uniform(-0.2, 0.2, n))


def throughput(cfg, base, n: int, n_steps: int, seed: int = 0, dtype=np.float64) -> float:
    """Variant-steps per second of the NumPy closed loop over n variants."""
    hp, mass = variant_values(n, float(np.asarray(base.plant.mass)), seed)
    return simulate(cfg, base, hp, mass, n_steps, dtype)[0]
