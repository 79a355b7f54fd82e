"""The 6-DOF cable robot (public name): kinematics, model and plant maths of
`jaxmpc.plants.cable_robot`, quaternion helpers, and its parameter files
(`from_toml`, `default_params`, `default_trajectory`)."""

from jaxmpc.core.quaternions import (quat_exp, quat_multiply, quat_normalize,  # noqa: F401
                                     quat_rate, quat_to_rotation)
from jaxmpc.io.params import default_plant_file, load_plant_file
from jaxmpc.plants.cable_robot import *  # noqa: F401,F403 - the public face of the plant
from jaxmpc.plants.cable_robot import CableRobotParams, Trajectory


def from_toml(path) -> CableRobotParams:
    """Loads and validates a cable-robot parameter file (see `jaxmpc/data/cable_robot.toml`).

    Raises:
      ValueError: naming the file and the first missing, unknown, non-finite or
        out-of-range field.
    """
    return load_plant_file("cable_robot", path)[0]


def default_params() -> CableRobotParams:
    """The shipped default robot (`jaxmpc/data/cable_robot.toml`)."""
    return default_plant_file("cable_robot")[0]


def default_trajectory() -> Trajectory:
    """The shipped 0.95 m, 1 s vertical quintic move."""
    return default_plant_file("cable_robot")[1]
