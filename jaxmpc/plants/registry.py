"""Plant name -> everything jaxmpc knows about that plant, in one place.

The branches on the plant's name live here only. Every other module asks
`registry.get(name)` for a `PlantKind` and calls its functions, so a new plant is one
new entry here (and its dynamics module), not an edit in every room.

A `PlantKind` bundles, for one plant family:
  * the hand-written dynamics (`dynamics`, a `base.Plant`);
  * the controller's model terms at a measured state (`model_terms`; the robot
    runs forward kinematics first, warm-started from the last pose);
  * its reference: joint samples, when the move ends, the holding current, the
    first pose estimate;
  * the variant vocabulary's physical meaning: how a payload changes the
    parameters (`add_payload`) and which fields a relative error may scale
    (`relative_fields`).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

from jaxmpc import references
from jaxmpc.core.quaternions import identity_quaternion
from jaxmpc.plants import cable_robot, pendulum
from jaxmpc.plants.base import Plant

BACKENDS = ("jax", "mjx", "pallas", "cpu_kernel")
PALLAS_PLANTS = ("cable_robot",)
"""Plants whose step has a fused kernel (`jaxmpc.plants.cable_pallas` on a GPU,
`jaxmpc.plants.cable_ckernel` on a CPU: backends "pallas" and "cpu_kernel")."""


class PlantKind(NamedTuple):
    """One plant family (see the module docstring).

    Attributes:
      name: "pendulum" or "cable_robot".
      n_joints: joints (and actuators) n.
      dynamics: the hand-written plant (`base.Plant`).
      joint_reference: (model params, reference, n_samples, Ts) -> JointReference.
      move_end_time: (reference) -> when the reference stops changing [s].
      holding_current: (params, reference) -> (n,) current holding the plant at
        rest at the start [A].
      initial_pose: (reference, dtype) -> the first pose estimate (robot:
        (position (3,), quat (4,)); pendulum: ()).
      model_terms: (model params, q (n,), qd (n,), pose, fk_iterations, Ts) ->
        (M (n, n), h_N (n,), next pose, FK residual () [rad]); the robot's pose is
        the FK's warm start (`cable_robot.model_from_joints`).
      add_payload: (params, mass [kg], inertia [kg m^2]) -> params with the payload.
      relative_fields: {axis suffix: parameter attribute} that a relative
        model/plant error may scale (e.g. "inertia" -> "inertia_diag").
      paper_horizon: (reference, task) -> the paper's H_p.
    """

    name: str
    n_joints: int
    dynamics: Plant
    joint_reference: Callable
    move_end_time: Callable
    holding_current: Callable
    initial_pose: Callable
    model_terms: Callable
    add_payload: Callable
    relative_fields: dict
    paper_horizon: Callable

    def defaults(self) -> tuple[Any, Any]:
        """(default parameters, default reference) from the shipped files."""
        from jaxmpc.io.params import default_plant_file  # the TOML loader, on demand

        return default_plant_file(self.name)


# ---------------------------------------------------------------- pendulum


def _pendulum_payload(p: pendulum.PendulumParams, mass, inertia) -> pendulum.PendulumParams:
    """A point payload of `mass` at the link's tip, with its own `inertia` about its
    centre: the centre of mass moves out, the pivot inertia grows by I + m L^2."""
    total = p.mass + mass
    L = p.tip_distance
    return dataclasses.replace(
        p, mass=total, com_distance=(p.mass * p.com_distance + mass * L) / total,
        inertia_pivot=p.inertia_pivot + inertia + mass * L * L)


def _pendulum_terms(model, q, qd, pose, fk_iterations, Ts):
    del fk_iterations, Ts
    M, h = pendulum.terms(model, q, qd)
    return M, h, pose, jnp.zeros((), q.dtype)


PENDULUM = PlantKind(
    name="pendulum",
    n_joints=1,
    dynamics=Plant(
        initial_state=lambda p, reference: pendulum.initial_state(p),
        step=pendulum.step,
        joints=pendulum.joints,
        tensions=lambda p, s, torque: jnp.full((cable_robot.N_CABLES,), jnp.inf, s.q.dtype)),
    joint_reference=lambda model, e, n, Ts: references.velocity_steps(
        e.velocity_steps, e.step_duration, n, Ts),
    move_end_time=lambda e: (e.velocity_steps.shape[0] - 1) * e.step_duration,
    holding_current=lambda p, e: jnp.zeros(1, p.mass.dtype),
    initial_pose=lambda e, dtype: (),
    model_terms=_pendulum_terms,
    add_payload=_pendulum_payload,
    relative_fields={f: f for f in ("mass", "com_distance", "inertia_pivot", "rotor_inertia",
                                    "torque_constant", "viscous_friction", "coulomb_friction")},
    paper_horizon=lambda e, task: e.horizon_velocity,
)


# -------------------------------------------------------------- cable robot


def _robot_terms(model, q, qd, pose, fk_iterations, Ts):
    return cable_robot.model_from_joints(model, q, qd, pose, Ts, fk_iterations)


def _robot_hold(p: cable_robot.CableRobotParams, traj) -> jax.Array:
    dtype = p.mass.dtype
    return cable_robot.bias(p, traj.start, identity_quaternion(dtype),
                            jnp.zeros(6, dtype)) / p.torque_constant


CABLE_ROBOT = PlantKind(
    name="cable_robot",
    n_joints=cable_robot.N_CABLES,
    dynamics=Plant(
        initial_state=lambda p, traj: cable_robot.initial_state(
            p, traj.start, identity_quaternion(p.mass.dtype)),
        step=cable_robot.step,
        joints=cable_robot.joints,
        tensions=cable_robot.cable_tensions,
        step_with_tensions=cable_robot.step_with_tensions),
    joint_reference=references.robot_joint_reference,
    move_end_time=lambda traj: traj.duration,
    holding_current=_robot_hold,
    initial_pose=lambda traj, dtype: (traj.start.astype(dtype), identity_quaternion(dtype)),
    model_terms=_robot_terms,
    add_payload=lambda p, mass, inertia: dataclasses.replace(
        p, mass=p.mass + mass, inertia_diag=p.inertia_diag + inertia),
    relative_fields={"mass": "mass", "inertia": "inertia_diag", "pulley_radius": "pulley_radius",
                     "pulley_inertia": "pulley_inertia", "viscous_friction": "viscous_friction",
                     "torque_constant": "torque_constant"},
    paper_horizon=lambda traj, task: (traj.horizon_velocity if task == "velocity"
                                      else traj.horizon_position),
)

KINDS = {k.name: k for k in (PENDULUM, CABLE_ROBOT)}
PLANTS = tuple(KINDS)


def get(name: str) -> PlantKind:
    """The PlantKind called `name`.

    Raises:
      ValueError: for an unknown name, listing the known ones.
    """
    if name not in KINDS:
        raise ValueError(f"plant: got {name!r}; expected one of {PLANTS}")
    return KINDS[name]


def check_backend(name: str, backend: str) -> None:
    """Raises ValueError for an unknown backend, or one that `name` does not have."""
    if backend not in BACKENDS:
        raise ValueError(f"backend: got {backend!r}; expected one of {BACKENDS}")
    if backend in ("pallas", "cpu_kernel") and name not in PALLAS_PLANTS:
        raise ValueError(f"backend: {backend!r} exists for {PALLAS_PLANTS} only; got plant "
                         f"{name!r}")
    if backend == "cpu_kernel":
        from jaxmpc.core import ckernel

        if not ckernel.available():
            raise ValueError("backend: 'cpu_kernel' needs a C++ compiler (none found: install "
                             "g++ or set CXX) and XLA's FFI headers (jax.ffi.include_dir())")


def dynamics(name: str, backend: str = "jax") -> Plant:
    """The plant contract of `name` on `backend`: "jax", hand-written; "mjx", MuJoCo
    MJX (imported on demand, so that `import jaxmpc` never imports mujoco); "pallas",
    the hand-written plant whose step runs as one fused kernel under vmap (on a GPU;
    elsewhere in Pallas' interpreter, slowly; see `jaxmpc.plants.cable_pallas`);
    "cpu_kernel", the same step as one C++ kernel on the CPU (`jaxmpc.plants.cable_ckernel`)."""
    check_backend(name, backend)
    if backend == "mjx":
        from jaxmpc.plants import mjx

        return mjx.contract_plant(name)
    if backend == "pallas":
        from jaxmpc.plants import cable_pallas

        return get(name).dynamics._replace(step=cable_pallas.step, step_with_tensions=None)
    if backend == "cpu_kernel":
        from jaxmpc.plants import cable_ckernel

        return get(name).dynamics._replace(step=cable_ckernel.step,
                                           step_with_tensions=cable_ckernel.step_with_tensions)
    return get(name).dynamics


__all__ = ["BACKENDS", "CABLE_ROBOT", "KINDS", "PALLAS_PLANTS", "PENDULUM", "PLANTS", "PlantKind",
           "check_backend", "dynamics", "get"]
