"""The one plant contract.

A plant is three pure functions of a parameter pytree and a state pytree:

    step(params, state, torque (n,) [N m], dt [s]) -> state
    joints(params, state) -> (q (n,) [rad], qd (n,) [rad/s])
    tensions(params, state, torque (n,)) -> (6,) cable tensions [N]  (+inf: no cables)

plus `initial_state(params, reference) -> state`, the plant at rest at the start of
its reference, and optionally

    step_with_tensions(params, state, torque, dt) -> (step(...), tensions(...) at the start)

where the plant can give both from one evaluation (the cable robot's first RK4 stage
evaluates the plant at the start under the same torques); None: the loop calls `step`
and `tensions`. Whoever replaces `step` or `tensions` in a Plant replaces (or clears)
this one too, or the loop keeps running the old pair. The hand-written plants (`jaxmpc.plants.pendulum`,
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
    step_with_tensions: Callable | None = None


def step_and_tensions(plant: Plant, params, state, torque, dt):
    """(the next state, the cable tensions (6,) [N] at `state`) under `torque`, in
    one call where the plant shares the evaluation."""
    if plant.step_with_tensions is not None:
        return plant.step_with_tensions(params, state, torque, dt)
    return plant.step(params, state, torque, dt), plant.tensions(params, state, torque)


__all__ = ["Plant", "step_and_tensions"]
