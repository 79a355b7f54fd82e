"""The cable robot's hot paths written as unrolled scalar arithmetic.

Same maths as the array versions in `jaxmpc.cable_robot` (which stay as the
readable reference and are tested against these in float64), written on
tuples of scalars (`jaxmpc.core.unrolled`), so that under `vmap` every
operation is one elementwise loop over the batch and XLA fuses each
evaluation whole. The public functions of `jaxmpc.cable_robot` (step,
joints, forward_kinematics, terms, cable_tensions, joint_accelerations) call
these; nothing else should need to.

Closed forms used instead of `jax.jvp` (derivation in docs/issue13.md):
along the pose's own motion (twist [v, w], no acceleration), with
cable vector c_i = p + R a'_i - b_i, R a'_i = ra_i and rr_i = r_i rho_i,
  cdot_i = v + w x ra_i,   rhodot_i = c_i . cdot_i / rho_i,
  thetadot_i = K_i xdot = rhodot_i / r_i,
  (Kdot xdot)_i = (|cdot_i|^2 + c_i . (w x (w x ra_i)) - rhodot_i^2) / rr_i,
which is d^2 theta_i / dt^2 at zero acceleration.

Units: SI as in `jaxmpc.cable_robot`; vectors in world axes.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxmpc.core import integrators
from jaxmpc.core.unrolled import (axpy, cho_solve, cholesky, cross, dot, gram, pack, quat_exp,
                                  quat_mul, quat_normalize, rotation, symmetric_array, total,
                                  unpack)

N = 6
RK4, SEMI_IMPLICIT_EULER = 0, 1
"""Values of the static `integrator` option (see `step`)."""

# Substeps are unrolled up to this count (the RK4 stages always run in a scan);
# beyond it a `lax.scan` over substeps keeps compile time flat.
MAX_UNROLLED_SUBSTEPS = 4


PER_AXIS_FIELDS = ("pulley_radius", "pulley_inertia", "viscous_friction")
"""The parameters these kernels read through `_axis`: a scalar or a (6,) array."""


def _axis(x, i):
    """Entry i of a per-axis parameter (PER_AXIS_FIELDS) given as a scalar or a (6,) array."""
    return x if jnp.ndim(x) == 0 else x[i]


class Cables(NamedTuple):
    """Per cable i (lists of 6): ra (R a'_i, 3-tuple), c (cable vector,
    3-tuple) [m], rho (length) [m], r (pulley radius) [m], rr = r rho [m^2]."""

    ra: list
    c: list
    rho: list
    r: list
    rr: list


def cables(p, position, R) -> Cables:
    """Cable geometry at a pose (position 3-tuple [m], R rotation rows)."""
    ra, cv, rho, r, rr = [], [], [], [], []
    for i in range(N):
        a = unpack(p.a_local[i], 3)
        rai = tuple(dot(row, a) for row in R)
        ci = tuple(position[k] + rai[k] - p.b[i, k] for k in range(3))
        rhoi = jnp.sqrt(dot(ci, ci))
        ri = _axis(p.pulley_radius, i)
        ra.append(rai), cv.append(ci), rho.append(rhoi), r.append(ri), rr.append(ri * rhoi)
    return Cables(ra, cv, rho, r, rr)


def a_rows(g: Cables) -> list:
    """Rows A_i = [c_i, ra_i x c_i] (6-tuples) of A xdot = B thetadot, eq. (42)."""
    return [g.c[i] + cross(g.ra[i], g.c[i]) for i in range(N)]


def rates(g: Cables, v, w):
    """(thetadot_i [rad/s], (Kdot xdot)_i [rad/s^2]) along the twist (v, w)."""
    thetadot, kdx = [], []
    for i in range(N):
        ra_dot = cross(w, g.ra[i])
        c_dot = axpy(1.0, ra_dot, v)
        rho_dot = dot(g.c[i], c_dot) / g.rho[i]
        thetadot.append(rho_dot / g.r[i])
        kdx.append((dot(c_dot, c_dot) + dot(g.c[i], cross(w, ra_dot)) - rho_dot * rho_dot)
                   / g.rr[i])
    return thetadot, kdx


def body_inertia(p, R):
    """I_w = R diag(I) R^T, lower triangle (3 x 3) [kg m^2]."""
    inertia = unpack(p.inertia_diag, 3)
    return [[total(R[a][k] * inertia[k] * R[b][k] for k in range(3)) for b in range(a + 1)]
            for a in range(3)]


def _sym(S, i, j):
    return S[i][j] if j <= i else S[j][i]


def accelerations(p, position, R, v, w, torque, gyroscopic: int):
    """The plant's Cartesian accelerations xddot (6-tuple) [m/s^2, rad/s^2].

    (M_e + K^T I_p K) xddot = K^T (tau - K_nu thetadot - I_p Kdot xdot)
                              - [0, w x I_w w] - M_e w_g.
    Returns (xddot, K rows, thetadot, Kdot xdot) (lists of 6).
    """
    g = cables(p, position, R)
    A = a_rows(g)
    K = [tuple(a / g.rr[i] for a in A[i]) for i in range(N)]
    thetadot, kdx = rates(g, v, w)
    ip = [_axis(p.pulley_inertia, i) for i in range(N)]
    joint = [torque[i] - _axis(p.viscous_friction, i) * thetadot[i] - ip[i] * kdx[i]
             for i in range(N)]
    kip = [tuple(k * ip[i] for k in K[i]) for i in range(N)]
    Iw = body_inertia(p, R)
    mc = [[total(kip[i][a] * K[i][b] for i in range(N)) for b in range(a + 1)] for a in range(N)]
    for a in range(3):
        mc[a][a] = mc[a][a] + p.mass
        for b in range(a + 1):
            mc[3 + a][3 + b] = mc[3 + a][3 + b] + Iw[a][b]
    wrench = [total(K[i][a] * joint[i] for i in range(N)) for a in range(N)]
    wrench[2] = wrench[2] - p.mass * p.gravity
    if gyroscopic:
        Iww = tuple(total(_sym(Iw, a, b) * w[b] for b in range(3)) for a in range(3))
        gyro = cross(w, Iww)
        for a in range(3):
            wrench[3 + a] = wrench[3 + a] - gyro[a]
    xdd = cho_solve(cholesky(mc), wrench)
    return xdd, K, thetadot, kdx


def _thetaddot(xdd, K, kdx) -> list:
    """Pulley accelerations thetaddot = K xddot + Kdot xdot (list of 6) [rad/s^2] of an
    `accelerations` evaluation."""
    return [dot(K[i], xdd) + kdx[i] for i in range(N)]


def _tensions(p, torque, xdd, K, thetadot, kdx):
    """Cable tensions (6,) [N] of an `accelerations` evaluation (its outputs after
    torque), from each pulley's balance I_p thetaddot = tau + r t - K_nu thetadot."""
    thetaddot = _thetaddot(xdd, K, kdx)
    return pack([(_axis(p.pulley_inertia, i) * thetaddot[i]
                  + _axis(p.viscous_friction, i) * thetadot[i] - torque[i])
                 / _axis(p.pulley_radius, i) for i in range(N)])


def _dexp_inv(phi, w):
    c = cross(phi, w)
    return tuple(w[k] - 0.5 * c[k] + cross(phi, c)[k] / 12.0 for k in range(3))


def _rkmk4(p, position, quat, v, w, torque, h, gyroscopic, stages: str = "scan",
           tensions: bool = False):
    """One RK-Munthe-Kaas 4 substep on (position, phi, v, w), q = exp(phi) q0;
    with `tensions`, (the substep, the cable tensions at its start) from its first
    stage.

    The four stages run in `integrators.rk4`'s `lax.scan`: one evaluation in
    the compiled graph. Unrolled, XLA:CPU compiled the step for 70-145 s and
    re-fused cheap chains across stages (slower, not faster). `stages`: see
    `integrators.rk4` (the GPU kernel, `cable_pallas`, loops with "fori").
    """

    def f(y):
        c, phi, vv, ww = y
        # Normalised (a no-op up to round-off) for its divisions: they make XLA
        # store q, instead of re-fusing exp and the product into each of the
        # ~80 fusions that read R (measured 3x slower per evaluation).
        R = rotation(quat_normalize(quat_mul(quat_exp(phi), quat)))
        ev = accelerations(p, c, R, vv, ww, torque, gyroscopic)
        dy = (vv, _dexp_inv(phi, ww), ev[0][:3], ev[0][3:])
        return (dy, _tensions(p, torque, *ev)) if tensions else dy

    zero = tuple(jnp.zeros_like(position[0]) for _ in range(3))  # (in a kernel: lanes)
    out = integrators.rk4(f, (position, zero, v, w), h, stages, has_aux=tensions)
    (c, phi, vn, wn), t = out if tensions else (out, None)
    s = c, quat_normalize(quat_mul(quat_exp(phi), quat)), vn, wn
    return (s, t) if tensions else s


def _semi_implicit_euler(p, position, quat, v, w, torque, h, gyroscopic, stages: str = "",
                         tensions: bool = False):
    """Symplectic (semi-implicit) Euler: velocities first, then the pose with
    the new velocities; the orientation by the exact exponential. (`stages`: unused,
    one evaluation has no stages; the signature matches `_rkmk4`'s.)"""
    ev = accelerations(p, position, rotation(quat), v, w, torque, gyroscopic)
    xdd = ev[0]
    vn = axpy(h, xdd[:3], v)
    wn = axpy(h, xdd[3:], w)
    c = axpy(h, vn, position)
    q = quat_normalize(quat_mul(quat_exp(tuple(h * x for x in wn)), quat))
    return ((c, q, vn, wn), _tensions(p, torque, *ev)) if tensions else (c, q, vn, wn)


def advance(p, s, tau, h, substeps: int, gyroscopic: int, integrator: int = RK4,
            loops: bool = False, tensions: bool = False, stages: str | None = None):
    """`substeps` substeps of h [s] on s = (position, quat, velocity, omega) as tuples
    of scalars, under torques tau (tuple of 6) [N m]: written out, or with `loops`
    in `lax.fori_loop`s over the substeps and the RK4 stages (one evaluation in the
    code: the GPU kernel's form, `cable_pallas`). With `tensions` (not with `loops`),
    (s, the cable tensions (6,) [N] at the start, from the first evaluation).
    `stages`: how the RK4 stages are written (`integrators.rk4`; default "fori"
    with `loops`, else "scan"; "unrolled" for the CPU kernel, `cable_ckernel`)."""
    sub = _rkmk4 if integrator == RK4 else _semi_implicit_euler
    stages = stages or ("fori" if loops else "scan")
    one = lambda s: sub(p, *s, tau, h, gyroscopic, stages)  # noqa: E731
    if loops:
        if tensions:
            raise ValueError("advance: tensions need loops=False")
        return jax.lax.fori_loop(0, substeps, lambda _, s: one(s), s)
    t = None
    if tensions:
        s, t = sub(p, *s, tau, h, gyroscopic, stages, tensions=True)
        substeps -= 1
    for _ in range(substeps):
        s = one(s)
    return (s, t) if tensions else s


def step(p, position, quat, velocity, omega, torque, dt, substeps: int, gyroscopic: int,
         integrator: int = RK4, tensions: bool = False):
    """Advances the plant by dt [s] under constant torques; arrays in, arrays out.

    Args:
      position (3,) [m], quat (4,), velocity (3,) [m/s], omega (3,) world [rad/s],
      torque (6,) [N m]; substeps, gyroscopic, integrator, tensions: static.
    Returns:
      (position, quat, velocity, omega) as arrays; with `tensions`, (that, the cable
      tensions (6,) [N] at the start under these torques), read from the step's first
      plant evaluation instead of a second one.
    """
    h = dt / substeps
    tau = unpack(torque, N)
    s = (unpack(position, 3), unpack(quat, 4), unpack(velocity, 3), unpack(omega, 3))
    if substeps <= MAX_UNROLLED_SUBSTEPS:
        out = advance(p, s, tau, h, substeps, gyroscopic, integrator, tensions=tensions)
        s, t = out if tensions else (out, None)
        s = tuple(pack(x) for x in s)
        return (s, t) if tensions else s

    def body(arrays, _):
        # Every substep's first evaluation gives its tensions; the first substep's are kept.
        one = advance(p, tuple(unpack(y, y.shape[0]) for y in arrays), tau, h, 1, gyroscopic,
                      integrator, tensions=tensions)
        one, t = one if tensions else (one, None)
        return tuple(pack(x) for x in one), t

    s, ts = jax.lax.scan(body, tuple(pack(x) for x in s), None, length=substeps)
    return (s, ts[0]) if tensions else s


def joints(p, position, quat, velocity, omega):
    """(theta (6,) [rad], thetadot (6,) [rad/s]) of a plant state (arrays)."""
    g = cables(p, unpack(position, 3), rotation(unpack(quat, 4)))
    thetadot, _ = rates(g, unpack(velocity, 3), unpack(omega, 3))
    return pack([g.rho[i] / g.r[i] for i in range(N)]), pack(thetadot)


def _evaluate(p, position, quat, velocity, omega, torque, gyroscopic):
    """`accelerations` of a plant state and torques given as arrays."""
    return accelerations(p, unpack(position, 3), rotation(unpack(quat, 4)),
                         unpack(velocity, 3), unpack(omega, 3), unpack(torque, N), gyroscopic)


def cable_tensions(p, position, quat, velocity, omega, torque, gyroscopic):
    """Cable tensions (6,) [N] under torques (6,) [N m] (arrays); positive = taut."""
    return _tensions(p, unpack(torque, N),
                     *_evaluate(p, position, quat, velocity, omega, torque, gyroscopic))


def joint_accelerations(p, position, quat, velocity, omega, torque, gyroscopic):
    """(thetaddot (6,) [rad/s^2], thetadot (6,) [rad/s]) under torques (6,) [N m]."""
    xdd, K, thetadot, kdx = _evaluate(p, position, quat, velocity, omega, torque, gyroscopic)
    return pack(_thetaddot(xdd, K, kdx)), pack(thetadot)


def forward_kinematics(p, theta, position_guess, quat_guess, iterations: int):
    """Newton on the IKP residual (see `jaxmpc.cable_robot.forward_kinematics`).

    dx = -(A^T A)^-1 A^T (rr * (rho / r - theta)); then position += dx[:3],
    q <- normalize(exp(dx[3:]) q). Returns (position (3,), quat (4,),
    max_i |rho_i / r_i - theta_i| [rad] at the returned pose).
    """
    th = unpack(theta, N)
    c, q = unpack(position_guess, 3), unpack(quat_guess, 4)
    for _ in range(iterations):
        g = cables(p, c, rotation(q))
        A = a_rows(g)
        err = [g.rr[i] * (g.rho[i] / g.r[i] - th[i]) for i in range(N)]
        rhs = [total(A[i][j] * err[i] for i in range(N)) for j in range(N)]
        dx = cho_solve(cholesky(gram(A)), rhs)
        c = tuple(c[k] - dx[k] for k in range(3))
        q = quat_normalize(quat_mul(quat_exp(tuple(-x for x in dx[3:])), q))
    g = cables(p, c, rotation(q))
    residual = jnp.max(jnp.abs(pack([g.rho[i] / g.r[i] - th[i] for i in range(N)])))
    return pack(c), pack(q), residual


def terms(p, position, quat, theta_dot):
    """The model (M (6, 6) [kg m^2], h_N (6,) [N m]) of eqs. (52)-(55), and the
    twist J thetadot (6,) [m/s, rad/s] it is built on.

    J = A^-1 B = (A^T A)^-1 A^T diag(rr), one Cholesky factor for all seven
    right-hand sides (six columns of J and the twist); Jdot thetadot =
    -J Kdot xdot in closed form (module docstring).
    """
    R = rotation(unpack(quat, 4))
    g = cables(p, unpack(position, 3), R)
    A = a_rows(g)
    fac = cholesky(gram(A))
    td = unpack(theta_dot, N)
    # columns of J: J[:, k] = (A^T A)^-1 A_k rr_k
    Jc = [cho_solve(fac, tuple(a * g.rr[k] for a in A[k])) for k in range(N)]
    twist = tuple(total(Jc[k][a] * td[k] for k in range(N)) for a in range(N))
    _, kdx = rates(g, twist[:3], twist[3:])
    jdot_td = [-total(Jc[k][a] * kdx[k] for k in range(N)) for a in range(N)]
    Iw = body_inertia(p, R)
    # M_e J (rows a, columns k) and M_e (Jdot thetadot + w_g)
    MeJ = [[p.mass * Jc[k][a] for k in range(N)] for a in range(3)]
    MeJ += [[total(_sym(Iw, a, b) * Jc[k][3 + b] for b in range(3)) for k in range(N)]
            for a in range(3)]
    acc = list(jdot_td)
    acc[2] = acc[2] + p.gravity
    Me_acc = [p.mass * acc[a] for a in range(3)]
    Me_acc += [total(_sym(Iw, a, b) * acc[3 + b] for b in range(3)) for a in range(3)]
    M = [[total(Jc[j][a] * MeJ[a][k] for a in range(N)) for k in range(j + 1)] for j in range(N)]
    for j in range(N):
        M[j][j] = M[j][j] + _axis(p.pulley_inertia, j)
    h = [total(Jc[j][a] * Me_acc[a] for a in range(N)) + _axis(p.viscous_friction, j) * td[j]
         for j in range(N)]
    return symmetric_array(M), pack(h), pack(twist)
