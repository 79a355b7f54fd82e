"""Simulated plants behind one contract.

`step(plant_params, state, torque, dt) -> state` and
`joints(plant_params, state) -> (q, qd)`.

The hand-written JAX plants live in `jaxmpc.pendulum` and `jaxmpc.cable_robot`.
The MuJoCo MJX backend is `jaxmpc.plants.mjx`. This package does not import it,
so that `import jaxmpc` never imports mujoco: import it explicitly with
`from jaxmpc.plants import mjx`.
"""
