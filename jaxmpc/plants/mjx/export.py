"""Writing the MuJoCo models of both plants to MJCF files (`jaxmpc export-mjcf`)."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxmpc import cable_robot, pendulum
from jaxmpc.core.quaternions import identity_quaternion
from jaxmpc.plants.cable_robot import N_CABLES
from jaxmpc.plants.mjx.mjcf import Control, cable_robot_mjcf, pendulum_mjcf, per_axis


# ------------------------------------------------------------------- export


def export_mjcf(out_dir: str | Path, control: Control = "current") -> list[Path]:
    """Writes pendulum.xml and cable_robot.xml from the default parameters.

    Args:
      out_dir: directory (created if missing).
      control: "current" (default: the issue's actuators, gear K_m/r with
        ctrl = motor current [A] and ctrlrange = +-current_limit) or "torque"
        (the plant contract's input, gear 1/r and ctrl [N m]).
    Returns:
      the written paths. The robot file has a keyframe "hold": the trajectory's
      start pose and the model's static holding input there.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with jax.enable_x64(True):  # the file's numbers are the TOML's, not float32-rounded
        pp = pendulum.default_params()
        rp = cable_robot.default_params()
        start = np.asarray(cable_robot.default_trajectory().start, np.float64)
        hold = np.asarray(cable_robot.bias(
            rp, jnp.asarray(start), identity_quaternion(), jnp.zeros(N_CABLES)))
    if control == "current":
        hold = hold / per_axis(rp.torque_constant)
    paths = [out / "pendulum.xml", out / "cable_robot.xml"]
    paths[0].write_text(pendulum_mjcf(pp, control=control))
    paths[1].write_text(cable_robot_mjcf(rp, control=control, position=start, keyframe_ctrl=hold))
    return paths
