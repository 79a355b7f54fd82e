"""The direct-drive pendulum (public name): the plant and model maths of
`jaxmpc.plants.pendulum`, and its parameter files (`from_toml`, `default_params`)."""

from jaxmpc.io.params import default_plant_file, load_plant_file
from jaxmpc.plants.pendulum import *  # noqa: F401,F403 - the public face of the plant
from jaxmpc.plants.pendulum import PendulumExperiment, PendulumParams


def from_toml(path) -> PendulumParams:
    """Loads and validates a pendulum parameter file (see `jaxmpc/data/pendulum.toml`).

    Raises:
      ValueError: naming the file and the first missing, unknown, non-finite or
        out-of-range field.
    """
    return load_plant_file("pendulum", path)[0]


def default_params() -> PendulumParams:
    """The shipped default pendulum (`jaxmpc/data/pendulum.toml`)."""
    return default_plant_file("pendulum")[0]


def default_experiment() -> PendulumExperiment:
    """The shipped Fig. 2 velocity-step experiment."""
    return default_plant_file("pendulum")[1]
