"""jaxmpc: closed-form predictive robot control, differentiable and batched in JAX.

Public modules (pure maths first, then the commands' rooms):
  pendulum, cable_robot   the plants and models, with their parameter files
  mpc                     closed-form laws (19), (30), preview, general (H_c, lambda)
  pid, control, sensors   PID, controllers as init/update pairs, encoders
  references, rollout     trajectories; one closed loop -> Metrics
  variants                payload, mismatch, noise: one vocabulary for every command
  sweep, tuning           vmapped resumable sweeps; gradient autotuning (`jaxmpc.tune`)
  stability, reproduce    closed-loop spectral radius maps; the paper's experiments
The MuJoCo MJX backend is `jaxmpc.plants.mjx` (imported on demand).
"""

from jaxmpc import (cable_robot, control, mpc, pendulum, pid, references, rollout, sensors,
                    variants)
from jaxmpc.rollout import LoopConfig, Metrics, Scenario, default_scenario
from jaxmpc.tuning import tune

__all__ = [
    "LoopConfig", "Metrics", "Scenario", "cable_robot", "control", "default_scenario", "mpc",
    "pendulum", "pid", "references", "rollout", "sensors", "tune", "variants",
]
