"""Parameter files of both plants: schema, loading, and the shipped defaults.

Loading is strict and happens before anything is traced. A file with a missing,
unknown, non-numeric, non-finite or out-of-range field raises a `SpecError` (a
`ValueError`) that names the file, the field (as `section.key`) and the allowed range.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import numpy as np

from jaxmpc.core.pytree import from_values
from jaxmpc.io.schema import Number, SpecError, flatten, nested, validate
from jaxmpc.io.toml import packaged_path, read_toml
from jaxmpc.plants.cable_robot import N_CABLES, CableRobotParams, Trajectory
from jaxmpc.plants.pendulum import PendulumExperiment, PendulumParams

# TOML key -> (dataclass attribute, field). Units are shown in error messages.
PENDULUM_FIELDS: dict[str, tuple[str, Number]] = {
    "gravity": ("gravity", Number(0.0, 100.0, unit="m/s^2")),
    "servo_rate_hz": ("servo_rate_hz", Number(0.0, 1e5, lo_open=True, unit="Hz")),
    "link.mass": ("mass", Number(0.0, 1e3, lo_open=True, unit="kg")),
    "link.com_distance": ("com_distance", Number(0.0, 10.0, unit="m")),
    "link.inertia_pivot": ("inertia_pivot", Number(0.0, 1e3, lo_open=True, unit="kg m^2")),
    "link.tip_distance": ("tip_distance", Number(0.0, 10.0, unit="m", default=0.30)),
    "motor.rotor_inertia": ("rotor_inertia", Number(0.0, 1e3, unit="kg m^2")),
    "motor.torque_constant": ("torque_constant", Number(0.0, 1e3, lo_open=True, unit="N m/A")),
    "motor.current_limit": ("current_limit", Number(0.0, 1e4, lo_open=True, unit="A")),
    "motor.viscous_friction": ("viscous_friction", Number(0.0, 1e3, unit="N m s/rad")),
    "motor.coulomb_friction": ("coulomb_friction", Number(0.0, 1e3, unit="N m")),
    "motor.coulomb_velocity_scale": ("coulomb_velocity_scale",
                                     Number(0.0, 10.0, lo_open=True, unit="rad/s", default=1e-2)),
    "motor.encoder_counts_per_rev": ("encoder_counts_per_rev",
                                     Number(1.0, 2.0**32, integer=True, unit="counts/rev")),
    "simulation.substeps": ("substeps", Number(1, 1000, integer=True, default=2)),
    # 0 = RK4 (default), 1 = semi-implicit Euler (benchmarks/integrator_accuracy.py).
    "simulation.integrator": ("integrator", Number(0, 1, integer=True, default=0)),
}
PENDULUM_EXPERIMENT_FIELDS: dict[str, tuple[str, Number]] = {
    "experiment.horizon_velocity": ("horizon_velocity", Number(1, 10_000, integer=True)),
    # velocity_steps: a list of any length; its shape is fixed per file (see _fields).
    "experiment.step_duration": ("step_duration", Number(0.0, 1e4, lo_open=True, unit="s")),
}
CABLE_ROBOT_FIELDS: dict[str, tuple[str, Number]] = {
    "gravity": ("gravity", Number(0.0, 100.0, unit="m/s^2")),
    "servo_rate_hz": ("servo_rate_hz", Number(0.0, 1e5, lo_open=True, unit="Hz")),
    "frame.b": ("b", Number(-100.0, 100.0, shape=(N_CABLES, 3), unit="m")),
    "end_effector.mass": ("mass", Number(0.0, 1e3, lo_open=True, unit="kg")),
    "end_effector.inertia_diag": ("inertia_diag",
                                  Number(0.0, 1e3, lo_open=True, shape=(3,), unit="kg m^2")),
    "end_effector.a_local": ("a_local", Number(-10.0, 10.0, shape=(N_CABLES, 3), unit="m")),
    "actuators.pulley_radius": ("pulley_radius", Number(0.0, 1.0, lo_open=True, unit="m")),
    "actuators.pulley_inertia": ("pulley_inertia", Number(0.0, 1e2, unit="kg m^2")),
    "actuators.viscous_friction": ("viscous_friction", Number(0.0, 1e2, unit="N m s/rad")),
    "actuators.torque_constant": ("torque_constant",
                                  Number(0.0, 1e3, lo_open=True, unit="N m/A")),
    "actuators.current_limit": ("current_limit", Number(0.0, 1e4, lo_open=True, unit="A")),
    "actuators.encoder_counts_per_rev": ("encoder_counts_per_rev",
                                         Number(1.0, 2.0**32, integer=True, unit="counts/rev")),
    # Two RK4 substeps of 1 ms: over the 1.2 s closed-loop move the joint angles
    # differ from an 8-substep run by 1.2e-13 rad (1 substep: 4.9e-13 rad).
    "simulation.substeps": ("substeps", Number(1, 1000, integer=True, default=2)),
    "simulation.gyroscopic": ("gyroscopic", Number(0, 1, integer=True, default=1)),
    # 0 = RK4 (default), 1 = semi-implicit Euler (benchmarks/integrator_accuracy.py).
    "simulation.integrator": ("integrator", Number(0, 1, integer=True, default=0)),
}
TRAJECTORY_FIELDS: dict[str, tuple[str, Number]] = {
    "trajectory.start": ("start", Number(-100.0, 100.0, shape=(3,), unit="m")),
    "trajectory.end": ("end", Number(-100.0, 100.0, shape=(3,), unit="m")),
    "trajectory.duration": ("duration", Number(0.0, 1e4, lo_open=True, unit="s")),
    "trajectory.horizon_velocity": ("horizon_velocity", Number(1, 10_000, integer=True)),
    "trajectory.horizon_position": ("horizon_position", Number(1, 10_000, integer=True)),
}


def _load(tree: dict, source: str, *groups: Mapping[str, tuple[str, Number]]) -> list[dict]:
    """Validates `tree` against the union of `groups`; returns {attr: value} per group."""
    fields = {k: f for g in groups for k, (_, f) in g.items()}
    values = flatten(validate(tree, nested(fields), source))
    return [{attr: values[k] for k, (attr, _) in g.items()} for g in groups]


def _pendulum(tree: dict, source: str) -> tuple[PendulumParams, PendulumExperiment]:
    steps = tree.get("experiment", {}).get("velocity_steps") if isinstance(
        tree.get("experiment"), dict) else None
    n = len(steps) if isinstance(steps, list) and steps else 1
    experiment = dict(PENDULUM_EXPERIMENT_FIELDS)
    experiment["experiment.velocity_steps"] = (
        "velocity_steps", Number(-1e4, 1e4, shape=(n,), unit="rad/s"))
    p, e = _load(tree, source, PENDULUM_FIELDS, experiment)
    if p["inertia_pivot"] < p["mass"] * p["com_distance"] ** 2:
        raise SpecError(source, "link.inertia_pivot", f"{p['inertia_pivot']:g}",
                        f"at least mass * com_distance^2 = {p['mass'] * p['com_distance']**2:g} "
                        "kg m^2 (parallel-axis theorem)")
    return (from_values(PendulumParams, p, ("substeps", "integrator")),
            from_values(PendulumExperiment, e))


def _cable_robot(tree: dict, source: str) -> tuple[CableRobotParams, Trajectory]:
    p, t = _load(tree, source, CABLE_ROBOT_FIELDS, TRAJECTORY_FIELDS)
    inertia = np.asarray(p["inertia_diag"])
    for i in range(3):
        if inertia[i] > inertia[(i + 1) % 3] + inertia[(i + 2) % 3]:
            raise SpecError(source, "end_effector.inertia_diag", repr(inertia.tolist()),
                            "principal moments each at most the sum of the other two "
                            "(triangle inequality)")
    return (from_values(CableRobotParams, p, ("substeps", "gyroscopic", "integrator")),
            from_values(Trajectory, t))


_LOADERS = {"pendulum": _pendulum, "cable_robot": _cable_robot}


def parse_plant_tree(plant: str, tree: dict, source: str) -> tuple[Any, Any]:
    """(parameters, experiment/trajectory) of a parsed parameter tree of `plant`."""
    return _LOADERS[plant](tree, source)


def load_plant_file(plant: str, path: str | Path) -> tuple[Any, Any]:
    """(parameters, experiment/trajectory) of a validated parameter file of `plant`.

    Raises:
      SpecError (a ValueError): naming the first missing, unknown, non-numeric,
        non-finite or out-of-range field. FileNotFoundError: no such file.
    """
    tree, _ = read_toml(path)
    return parse_plant_tree(plant, tree, Path(path).name)


def default_plant_file(plant: str) -> tuple[Any, Any]:
    """The shipped defaults of `plant` (`jaxmpc/data/<plant>.toml`)."""
    return load_plant_file(plant, packaged_path(f"{plant}.toml"))


__all__ = ["CABLE_ROBOT_FIELDS", "PENDULUM_FIELDS", "TRAJECTORY_FIELDS", "default_plant_file",
           "load_plant_file", "parse_plant_tree"]
