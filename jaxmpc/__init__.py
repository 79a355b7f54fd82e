"""jaxmpc: closed-form predictive robot control, differentiable and batched in JAX.

Modules:
  pendulum, cable_robot   plants and joint-space models (pure, jittable)
  mpc                     closed-form laws (19), (30), preview, general (H_c, lambda)
  pid, control, sensors   PID, controllers as init/update pairs, encoders
  references, rollout     trajectories; one closed loop -> Metrics
  sweep, report           vmapped, sharded, resumable sweeps; plots
  tuning                  gradient autotuning with optax (`jaxmpc.tune`)
  stability               linearised closed-loop spectral radius maps
The MuJoCo MJX backend is `jaxmpc.plants.mjx` (imported on demand).
"""

from jaxmpc import (cable_robot, control, mpc, params, pendulum, pid, references, rollout,
                    sensors)
from jaxmpc.rollout import LoopConfig, Metrics, Scenario, default_scenario
from jaxmpc.tuning import tune

__all__ = [
    "LoopConfig", "Metrics", "Scenario", "cable_robot", "control", "default_scenario", "mpc",
    "params", "pendulum", "pid", "references", "rollout", "sensors", "tune",
]
