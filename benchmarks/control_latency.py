"""Per-step control latency of the predictive laws on one CPU core, beside the
paper's Table I, and the closed form against the same problem solved as a QP
with OSQP.

What is timed: one jitted call from Python per control step for a single
6-DOF cable robot, in float32, median over many calls after warm-up
(`block_until_ready` included, so each number holds the ~10 us dispatch floor
of a jitted call). The rows:
  * the velocity law (19) and position law (30) alone, from given (M, h_N);
  * with the model terms (`cable_robot.terms`: J, Jdot thetadot, M, h_N);
  * with forward kinematics first (`cable_robot.forward_kinematics`, 4 Newton
    iterations warm-started 1 mm / 0.3 deg off), as the paper's robot runs;
  * the general position MPC (H_c = 3, causal prediction, Cholesky);
  * the deployable full step (`jaxmpc.realtime`): AOT-compiled, and as generated
    C++ called through ctypes (`native_position_step`, no JAX on the call path);
  * the PID and PD baselines (`jaxmpc.pid`), when that module exists.
The paper's numbers (PID 506 us, predictive 281 us, PD 209 us) are the mean
computation time on a QNX real-time PC of about 2009 and are shown for scale
only: different hardware and software (RT-Lab on QNX), and no Python dispatch.

OSQP comparison: cost (28) at H_p = 14, 6 joints, written as the QP
min 1/2 u'Pu + q'u subject to -u_max <= u <= u_max (inactive at the chosen
state), with P, q built in numpy from the same (M, h_N) (not timed: favours
OSQP). OSQP runs with eps_abs = eps_rel = 1e-7 and no polishing (no active
set), and its solution is asserted equal to the closed form first. Timed:
setup once then per step `update(q=...)` + `solve()` (warm-started, fixed P: the
best case), per step `update(Px=..., q=...)` + `solve()` (a new M every step,
as on the robot), and a full `setup` + `solve`. Each is divided by the closed
form's jitted call latency and by its batched per-instance time (vmap over
B instances, total time / B).

Run on one core, idle machine:
    taskset -c 0 python benchmarks/control_latency.py
The script also pins itself to one core (os.sched_setaffinity) unless
--no-pin, and sets XLA_FLAGS for single-threaded XLA CPU before importing jax.
Runtime: about a minute (mostly compilation).
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import sys
import time

os.environ.setdefault(
    "XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
)
os.environ.setdefault("JAX_PLATFORMS", "cpu")


def _parse():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--calls", type=int, default=3000, help="timed calls per row")
    ap.add_argument("--warmup", type=int, default=200)
    ap.add_argument("--batch", type=int, default=16384, help="instances for the batched rows")
    ap.add_argument("--no-pin", action="store_true", help="do not pin to one CPU core")
    ap.add_argument("--no-osqp", action="store_true", help="skip the OSQP comparison")
    ap.add_argument("--only", nargs="*", help="rows whose name contains one of these words")
    return ap.parse_args()


ARGS = _parse()
if not ARGS.no_pin and hasattr(os, "sched_setaffinity"):
    os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jaxmpc import cable_robot, mpc, realtime  # noqa: E402
from jaxmpc.core import ckernel  # noqa: E402

PAPER_US = {"pid": 506.0, "predictive": 281.0, "pd": 209.0}
HP_VEL, HP_POS, HC = 11, 14, 3


def _median_us(fn, *args, calls=None, warmup=None):
    calls, warmup = calls or ARGS.calls, warmup or ARGS.warmup
    for _ in range(warmup):
        jax.block_until_ready(fn(*args))
    ts = np.empty(calls)
    for i in range(calls):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        ts[i] = time.perf_counter() - t0
    return 1e6 * float(np.median(ts)), 1e6 * float(np.percentile(ts, 90))


def _batched_us(fn, args, reps=10):
    jax.block_until_ready(fn(*args))
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        ts.append(time.perf_counter() - t0)
    return 1e6 * float(np.median(ts)) / ARGS.batch


# ----------------------------------------------------------------- scenario


def scenario():
    """A state on the paper's move (0.2 s in, rising), in float32."""
    p = cable_robot.default_params()
    traj = cable_robot.default_trajectory()
    Ts = 1.0 / float(p.servo_rate_hz)
    quat = jnp.array([1.0, 0.0, 0.0, 0.0], jnp.float32)
    pos = traj.start + jnp.array([0.0, 0.0, 0.10])
    twist = jnp.array([0.0, 0.0, 0.8, 0.0, 0.0, 0.0], jnp.float32)
    theta = cable_robot.inverse_kinematics(p, pos, quat)
    theta_dot = cable_robot.inverse_jacobian(p, pos, quat) @ twist
    # the next reference sample, a little ahead of the state (small tracking error)
    pos_next = pos + twist[:3] * Ts + jnp.array([0.0, 0.0, 2e-4])
    r = cable_robot.inverse_kinematics(p, pos_next, quat)
    dr = r - cable_robot.inverse_kinematics(p, pos_next - twist[:3] * Ts, quat)
    # warm start: the last pose, 1 mm and 0.3 deg off
    guess_pos = pos + jnp.array([1e-3, -1e-3, 1e-3])
    guess_quat = cable_robot.quat_multiply(
        cable_robot.quat_exp(jnp.array([0.0, np.deg2rad(0.3), 0.0], jnp.float32)), quat)
    K_tau = jnp.diag(p.torque_constant * jnp.ones(6, jnp.float32))
    M, h_n = cable_robot.terms(p, pos, quat, theta_dot)
    return dict(p=p, Ts=Ts, pos=pos, quat=quat, theta=theta, theta_dot=theta_dot, r=r, dr=dr,
                r_vel=theta_dot * 1.01, guess_pos=guess_pos, guess_quat=guess_quat, K_tau=K_tau,
                M=M, h_n=h_n, d=jnp.zeros(6, jnp.float32), u_prev=jnp.zeros(6, jnp.float32))


# --------------------------------------------------------------- controllers


def controllers(s):
    p, Ts, K = s["p"], s["Ts"], s["K_tau"]
    Q = jnp.eye(6, dtype=jnp.float32)
    lam = 1e-8 * jnp.eye(6, dtype=jnp.float32)

    def vel_law(M, h, qd, r, d):
        return mpc.velocity_control(M, h, K, qd, r, d, HP_VEL, Ts)

    def vel_terms(pos, quat, qd, r, d):
        M, h = cable_robot.terms(p, pos, quat, qd)
        return vel_law(M, h, qd, r, d)

    def vel_full(theta, qd, gpos, gquat, r, d):
        pos, quat, _ = cable_robot.forward_kinematics(p, theta, gpos, gquat)
        return vel_terms(pos, quat, qd, r, d)

    def pos_law(M, h, q, qd, r, dr, d):
        return mpc.position_control(M, h, K, q, qd, r, dr, d, HP_POS, Ts)

    def pos_full(theta, qd, gpos, gquat, r, dr, d):
        pos, quat, _ = cable_robot.forward_kinematics(p, theta, gpos, gquat)
        M, h = cable_robot.terms(p, pos, quat, qd)
        return pos_law(M, h, theta, qd, r, dr, d)

    def pos_full_old(theta, qd, gpos, gquat, r, dr, d):
        # the array / jvp implementation before the unrolled kernels
        pos, quat, _ = cable_robot.forward_kinematics_reference(p, theta, gpos, gquat)
        M, h = cable_robot.terms_reference(p, pos, quat, qd)
        return pos_law(M, h, theta, qd, r, dr, d)

    def gen_law(M, h, q, qd, r, dr, d, u_prev):
        return mpc.general_position_control(M, h, K, q, qd, r, dr, d, u_prev, HP_POS, HC, Q, lam,
                                            Ts, Hp_max=HP_POS)

    def gen_full(theta, qd, gpos, gquat, r, dr, d, u_prev):
        pos, quat, _ = cable_robot.forward_kinematics(p, theta, gpos, gquat)
        M, h = cable_robot.terms(p, pos, quat, qd)
        return gen_law(M, h, theta, qd, r, dr, d, u_prev)

    law_args = (s["M"], s["h_n"], s["theta"], s["theta_dot"], s["r"], s["dr"], s["d"])
    fk_args = (s["theta"], s["theta_dot"], s["guess_pos"], s["guess_quat"])
    rows = [
        ("velocity (19), law only", vel_law,
         (s["M"], s["h_n"], s["theta_dot"], s["r_vel"], s["d"]), None),
        ("velocity (19) + model terms", vel_terms,
         (s["pos"], s["quat"], s["theta_dot"], s["r_vel"], s["d"]), None),
        ("velocity (19) + FK + model terms", vel_full, fk_args + (s["r_vel"], s["d"]), None),
        ("position (30), law only", pos_law, law_args, None),
        ("position (30) + FK + terms, old path (jit)", pos_full_old,
         fk_args + (s["r"], s["dr"], s["d"]), None),
        ("position (30) + FK + model terms (jit)", pos_full, fk_args + (s["r"], s["dr"], s["d"]),
         "predictive"),
        ("position (30) + FK + model terms (AOT)", ("aot_of", pos_full),
         fk_args + (s["r"], s["dr"], s["d"]), None),
        ("full step, AOT (realtime, array, FK x1: default)", ("rt", "array", 1), None,
         "predictive"),
        ("full step, AOT (realtime, array, FK x4)", ("rt", "array", 4), None, "predictive"),
        ("full step, AOT (realtime, array, FK x3)", ("rt", "array", 3), None, "predictive"),
        ("full step, AOT (realtime, unrolled, FK x3)", ("rt", "unrolled", 3), None, None),
        ("full step, native C (realtime.native_position_step)", ("native", 1), None,
         "predictive"),
        (f"general position MPC Hc={HC}, law only", gen_law, law_args + (s["u_prev"],), None),
        (f"general position MPC Hc={HC} + FK + terms", gen_full,
         fk_args + (s["r"], s["dr"], s["d"], s["u_prev"]), None),
    ]
    if importlib.util.find_spec("jaxmpc.pid") is not None:
        from jaxmpc import pid

        u_max = p.current_limit
        hold = s["h_n"] / jnp.diagonal(K)

        def pid_step(gains, state, error, y):
            return pid.update(gains, state, error, y, Ts, u_max)[0]

        f32 = lambda x: jnp.full(6, x, jnp.float32)  # noqa: E731
        pid_gains = pid.PIDGains(kp=f32(50.0), ki=f32(500.0), kd=f32(0.5), tau_f=f32(2e-3))
        pd_gains = pid_gains._replace(ki=f32(0.0))
        state = pid.init(jnp.zeros(6, jnp.float32), s["theta"], hold)
        err = s["r"] - s["theta"]
        rows += [
            ("PID (jaxmpc.pid.update)", pid_step, (pid_gains, state, err, s["theta"]), "pid"),
            ("PD (PID with ki = 0)", pid_step, (pd_gains, state, err, s["theta"]), "pd"),
        ]
    else:
        rows.append(("TODO: PID / PD rows (jaxmpc.pid not found)", None, None, "pid"))
    return rows


def _interleaved(s, rounds: int = 40, per_round: int = 100):
    """jit vs AOT vs the old path of the same full step, timed round-robin."""
    p, Ts, K = s["p"], s["Ts"], s["K_tau"]

    def full(fk, terms, iters):
        def f(theta, qd, gpos, gquat, r, dr, d):
            pos, quat, _ = fk(p, theta, gpos, gquat, iters)
            M, h = terms(p, pos, quat, qd)
            return mpc.position_control(M, h, K, theta, qd, r, dr, d, HP_POS, Ts)
        return f

    args = (s["theta"], s["theta_dot"], s["guess_pos"], s["guess_quat"], s["r"], s["dr"], s["d"])
    old = full(cable_robot.forward_kinematics_reference, cable_robot.terms_reference, 4)
    new = full(cable_robot.forward_kinematics, cable_robot.terms, 4)
    inputs = jnp.concatenate([s["theta"], s["r"], s["dr"]])
    cands = [("old path (array FK x4 + terms), jit", jax.jit(old), args),
             ("unrolled kernels (FK x4 + terms), jit", jax.jit(new), args),
             ("old path, AOT compiled", jax.jit(old).lower(*args).compile(), args)]
    for impl, it in (("array", 4), ("array", 3), ("array", 2), ("array", 1), ("unrolled", 3)):
        step, state = realtime.compiled_position_step(p, HP_POS, s["pos"], fk_iterations=it,
                                                      impl=impl)
        cands.append((f"realtime.compiled_position_step {impl} FK x{it}", step, (state, inputs)))
    if ckernel.compiler() is not None:
        step, state = realtime.native_position_step(p, HP_POS, s["pos"])
        cands.append(("realtime.native_position_step (C, FK x1)", step,
                      (state, np.asarray(inputs))))
    times = {name: [] for name, _, _ in cands}
    for _, f, a in cands:
        for _ in range(ARGS.warmup):
            jax.block_until_ready(f(*a))
    for _ in range(rounds):
        for name, f, a in cands:
            for _ in range(per_round):
                t0 = time.perf_counter()
                jax.block_until_ready(f(*a))
                times[name].append(time.perf_counter() - t0)
    return [(name, *(1e6 * float(np.percentile(times[name], q)) for q in (50, 10, 90)))
            for name, _, _ in cands]


# ---------------------------------------------------------------------- OSQP


def osqp_problem(s, M, h, q, qd, r, dr, d, Hp=HP_POS):
    """P, q of cost (28) (published predictor), normalised by sum (n^2/2)^2."""
    Ts = s["Ts"]
    Minv = np.linalg.inv(M)
    G = Minv @ np.asarray(s["K_tau"], np.float64)
    b = Minv @ h
    n = np.arange(1, Hp + 1, dtype=np.float64)
    c = n * n * Ts * Ts / 2
    f = q + n[:, None] * qd * Ts - (r + (n - 1)[:, None] * dr - d) - c[:, None] * b
    S = np.sum(c * c)
    P = 2 * G.T @ G
    qv = 2 * G.T @ (c @ f) / S
    return P, qv


def osqp_section(s, closed_call_us, closed_batched_us):
    try:
        import osqp
        from scipy import sparse
    except ImportError as e:  # pragma: no cover
        return [f"OSQP comparison skipped: {e}"]

    f64 = lambda x: np.asarray(x, np.float64)  # noqa: E731
    M, h, q, qd, r, dr, d = (f64(s[k]) for k in ("M", "h_n", "theta", "theta_dot", "r", "dr", "d"))
    u_max = float(s["p"].current_limit)
    P, qv = osqp_problem(s, M, h, q, qd, r, dr, d)
    A = sparse.identity(6, format="csc")
    lo, hi = -u_max * np.ones(6), u_max * np.ones(6)
    settings = dict(verbose=False, eps_abs=1e-7, eps_rel=1e-7, polishing=False, warm_starting=True)

    solver = osqp.OSQP()
    solver.setup(P=sparse.csc_matrix(np.triu(P)), q=qv, A=A, l=lo, u=hi, **settings)
    res = solver.solve()
    status = str(res.info.status).lower()
    assert "solved" in status, f"OSQP status {res.info.status}"

    u_closed32 = np.asarray(jax.jit(lambda *a: mpc.position_control(
        *a[:2], s["K_tau"], *a[2:], HP_POS, s["Ts"]))(
        s["M"], s["h_n"], s["theta"], s["theta_dot"], s["r"], s["dr"], s["d"]), np.float64)
    Kd = np.diagonal(f64(s["K_tau"]))
    P1, P2, P3 = (float(x) for x in mpc.coefficients(float(HP_POS)))
    u_closed64 = (h - 2 * M @ (P2 * qd * s["Ts"] + q - r + P3 * dr + d) / (P1 * s["Ts"]**2)) / Kd
    assert np.all(np.abs(u_closed64) < u_max), "bounds must be inactive for the comparison"
    scale = np.max(np.abs(u_closed64))
    err64 = np.max(np.abs(res.x - u_closed64)) / scale
    err32 = np.max(np.abs(u_closed32 - u_closed64)) / scale
    np.testing.assert_allclose(res.x, u_closed64, rtol=0, atol=1e-5 * scale)
    np.testing.assert_allclose(u_closed32, u_closed64, rtol=0, atol=1e-4 * scale)

    # Per-step problems: a small random walk of the state, and of M for the Px rows.
    rng = np.random.default_rng(0)
    steps = 400
    qs, Pxs = [], []
    for _ in range(steps):
        dq = 1e-4 * rng.normal(size=6)
        Pk, qk = osqp_problem(s, M * (1 + 1e-3 * rng.normal()), h, q + dq, qd, r, dr, d)
        qs.append(qk)
        Pxs.append(sparse.csc_matrix(np.triu(Pk)).data)

    def timed(step, n=steps):
        ts, inner = np.empty(n), np.empty(n)
        for i in range(n):
            t0 = time.perf_counter()
            out = step(i)
            ts[i] = time.perf_counter() - t0
            inner[i] = out.info.run_time  # OSQP's own: (setup or update) + solve
        return 1e6 * float(np.median(ts)), 1e6 * float(np.median(inner))

    def upd_q(i):
        solver.update(q=qs[i])
        return solver.solve()

    def upd_pq(i):
        solver.update(Px=Pxs[i], q=qs[i])
        return solver.solve()

    def fresh(i):
        sv = osqp.OSQP()
        sv.setup(P=sparse.csc_matrix(np.triu(P)), q=qs[i], A=A, l=lo, u=hi, **settings)
        return sv.solve()

    def numpy_closed(i):
        return (h - 2 * M @ (P2 * qd * Ts + q - r + P3 * dr + d) / (P1 * Ts * Ts)) / Kd

    Ts = s["Ts"]
    for _ in range(200):
        numpy_closed(0)
    tn = np.empty(2000)
    for i in range(tn.size):
        t0 = time.perf_counter()
        numpy_closed(i)
        tn[i] = time.perf_counter() - t0
    numpy_us = 1e6 * float(np.median(tn))

    for fn in (upd_q, upd_pq, fresh):  # warm-up
        for i in range(20):
            fn(i)
    rows = [("update(q) + solve, warm-started", *timed(upd_q)),
            ("update(Px, q) + solve (new M)", *timed(upd_pq)),
            ("setup + solve", *timed(fresh, n=200))]
    out = [
        f"OSQP {osqp.__version__} vs closed form (30): cost (28), Hp={HP_POS}, 6 joints, "
        f"eps_abs=eps_rel=1e-7; P, q built outside the timing.",
        f"  check: |u_osqp - u_closed64|/|u| = {err64:.1e}, float32 closed form {err32:.1e}",
        f"  closed form: {closed_call_us:8.1f} us per jitted call, "
        f"{closed_batched_us * 1e3:8.1f} ns per instance batched (vmap, B={ARGS.batch}); "
        f"the same formula in plain numpy float64 from Python: {numpy_us:.1f} us",
        "  ratios: OSQP wall time / closed-form jitted call; OSQP wall and in-C time / batched",
        f"  {'OSQP per step':34s} {'wall us':>9s} {'in-C us':>9s} {'wall/call':>10s} "
        f"{'wall/batch':>11s} {'in-C/batch':>11s}",
    ]
    for name, wall, inner in rows:
        out.append(f"  {name:34s} {wall:9.1f} {inner:9.1f} {wall / closed_call_us:9.1f}x "
                   f"{wall / closed_batched_us:10.0f}x {inner / closed_batched_us:10.0f}x")
    return out


# ---------------------------------------------------------------------- main


def main():
    assert not jax.config.jax_enable_x64, "the benchmark measures float32"
    t_start = time.perf_counter()
    s = scenario()
    table = []
    for name, fn, args, paper in controllers(s):
        if ARGS.only and not any(w in name for w in ARGS.only):
            continue
        if fn is None:
            table.append((name, float("nan"), float("nan"), float("nan"), paper))
            continue
        if isinstance(fn, tuple) and fn[0] == "aot_of":  # the same function, AOT-compiled
            t0 = time.perf_counter()
            compiled = jax.jit(fn[1]).lower(*args).compile()
            jax.block_until_ready(compiled(*args))
            compile_s = time.perf_counter() - t0
            med, p90 = _median_us(compiled, *args)
            table.append((name, med, p90, compile_s, paper))
            continue
        if isinstance(fn, tuple) and fn[0] == "native":
            # jaxmpc.realtime.native_position_step: the same step as generated C++,
            # called through ctypes (no JAX on the call path); compile_s includes g++.
            if ckernel.compiler() is None:
                table.append((name + " (no C++ compiler)", *(float("nan"),) * 3, paper))
                continue
            t0 = time.perf_counter()
            step, state = realtime.native_position_step(s["p"], HP_POS, s["pos"],
                                                        fk_iterations=fn[1])
            inputs = np.asarray(jnp.concatenate([s["theta"], s["r"], s["dr"]]))
            u, _ = step(state, inputs)
            compile_s = time.perf_counter() - t0
            assert np.all(np.isfinite(u)), name
            med, p90 = _median_us(step, state, inputs)
            table.append((name, med, p90, compile_s, paper))
            continue
        if isinstance(fn, tuple) and fn[0] == "rt":
            # jaxmpc.realtime: the full step (encoder rate, FK, terms, d, law, clip,
            # prediction) AOT-compiled, flat state: what a 500 Hz driver calls.
            t0 = time.perf_counter()
            step, state = realtime.compiled_position_step(s["p"], HP_POS, s["pos"],
                                                          fk_iterations=fn[2], impl=fn[1])
            inputs = jnp.concatenate([s["theta"], s["r"], s["dr"]])
            u, _ = jax.block_until_ready(step(state, inputs))
            compile_s = time.perf_counter() - t0
            assert np.all(np.isfinite(np.asarray(u))), name
            med, p90 = _median_us(step, state, inputs)
            table.append((name, med, p90, compile_s, paper))
            continue
        t0 = time.perf_counter()
        jitted = jax.jit(fn)
        u = jax.block_until_ready(jitted(*args))
        compile_s = time.perf_counter() - t0
        assert u.dtype == jnp.float32 and np.all(np.isfinite(np.asarray(u))), name
        med, p90 = _median_us(jitted, *args)
        table.append((name, med, p90, compile_s, paper))

    interleaved = _interleaved(s)

    # Batched closed form: vmap the position law (30) over B random states.
    B = ARGS.batch
    key = jax.random.split(jax.random.PRNGKey(0), 3)
    noise = lambda k, sc: sc * jax.random.normal(k, (B, 6), jnp.float32)  # noqa: E731
    batched_args = (
        jnp.broadcast_to(s["M"], (B, 6, 6)), jnp.broadcast_to(s["h_n"], (B, 6)),
        s["theta"] + noise(key[0], 1e-3), s["theta_dot"] + noise(key[1], 1e-2),
        jnp.broadcast_to(s["r"], (B, 6)), jnp.broadcast_to(s["dr"], (B, 6)),
        noise(key[2], 1e-5),
    )
    K, Ts = s["K_tau"], s["Ts"]
    batched = jax.jit(jax.vmap(lambda M, h, q, qd, r, dr, d: mpc.position_control(
        M, h, K, q, qd, r, dr, d, HP_POS, Ts)))
    closed_batched_us = _batched_us(batched, batched_args)
    closed_call_us = next((t[1] for t in table if t[0].startswith("position (30), law only")),
                          float("nan"))

    osqp_lines = [] if ARGS.no_osqp else osqp_section(s, closed_call_us, closed_batched_us)

    print()
    print(f"Per-step latency, one robot (6 joints), float32, jitted, one CPU core "
          f"(median / p90 over {ARGS.calls} calls after {ARGS.warmup} warm-up)")
    print(f"jax {jax.__version__}, {jax.devices()[0].device_kind}, XLA_FLAGS="
          f"{os.environ.get('XLA_FLAGS')!r}, affinity "
          f"{sorted(os.sched_getaffinity(0)) if hasattr(os, 'sched_getaffinity') else '?'}, "
          f"load avg {os.getloadavg()[0]:.1f}")
    print(f"{'controller step':50s} {'median us':>10s} {'p90 us':>8s} {'compile s':>10s} "
          f"{'paper Table I us':>17s}")
    for name, med, p90, comp, paper in table:
        ref = f"{PAPER_US[paper]:.0f} ({paper.upper() if paper != 'predictive' else paper})" \
            if paper else ""
        print(f"{name:50s} {med:10.1f} {p90:8.1f} {comp:10.2f} {ref:>17s}")
    print(f"{'position (30), batched, per instance':50s} {closed_batched_us:10.3f} "
          f"{'':8s} {'':10s} {'':>17s}   (vmap B={B})")
    print()
    print("Interleaved (round-robin, the same load for every row): the full position-MPC step")
    print(f"{'step':50s} {'median us':>10s} {'p10 us':>8s} {'p90 us':>8s}")
    for name, med, p10, p90 in interleaved:
        print(f"{name:50s} {med:10.1f} {p10:8.1f} {p90:8.1f}")
    print()
    for line in osqp_lines:
        print(line)
    print(f"\ntotal benchmark time {time.perf_counter() - t_start:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
