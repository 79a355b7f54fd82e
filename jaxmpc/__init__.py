"""jaxmpc: closed-form predictive robot control, differentiable and batched in JAX.

Public modules: `pendulum`, `cable_robot` (plants and models), `references`,
`params` (validated parameter pytrees).
"""

from jaxmpc import cable_robot, params, pendulum

__all__ = ["cable_robot", "params", "pendulum"]
