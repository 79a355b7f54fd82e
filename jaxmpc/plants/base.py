"""The one plant contract.

A plant is three pure functions of a parameter pytree and a state pytree:

    step(params, state, torque (n,) [N m], dt [s]) -> state
    joints(params, state) -> (q (n,) [rad], qd (n,) [rad/s])
    tensions(params, state, torque (n,)) -> (6,) cable tensions [N]  (+inf: no cables)

plus `initial_state(params, reference) -> state`, the plant at rest at the start of
its reference. The hand-written plants (`jaxmpc.plants.pendulum`,
`jaxmpc.plants.cable_robot`) and the MuJoCo MJX plants (`jaxmpc.plants.mjx`) both
fill it, so a rollout or a sweep takes either without change. `dt` is a Python float
(it fixes the substep count); everything else may be traced, vmapped or
differentiated.
"""

from __future__ import annotations

from typing import Callable, NamedTuple


class Plant(NamedTuple):
    """A simulated plant behind the contract (see the module docstring)."""

    initial_state: Callable
    step: Callable
    joints: Callable
    tensions: Callable


__all__ = ["Plant"]
