"""Linear stability of the closed loop (`jaxmpc stability SPEC`).

Rooms: `spec` (StabilityConfig, ValidationConfig, the [stability] table),
`points` (operating points, per plant), `chart` (local coordinates), `linear`
(the one-step map, its Jacobian and eigenvalues), `map` (over a sweep spec),
`validate` (the simulation check), `run` (the command and its files); the plots
are `jaxmpc.plots.stability`. The reference-preview study moved to
`jaxmpc.plots.preview`.

The map. One control period of the closed loop, `rollout.loop_step` (sensor
without quantisation and without noise, the robot's forward kinematics, the
d-estimator, the controller, the current limit, the plant over T_s), is a
map x_{k+1} = G(x_k) of the loop state. `linearise` differentiates it with
`jax.jacfwd` at an operating point; the spectral radius rho = max |eig| of
the Jacobian says whether small perturbations grow (rho > 1) or decay.

Coordinates (`chart`): deviations from the operating point, the unit
quaternions in local coordinates; the states that feed nothing back are left out.
Operating points (`points`): the robot held still at its start pose; the
pendulum turning at a constant speed (default 4 rad/s), linearised at one phase
of its gravity-driven periodic motion (over the phase, rho moves by less than
1e-4 at the default parameters: m g l_c T_s^2 / M ~ 1.5e-4 per step). At these
points every current is inside its limit, so the derivative of each clip is 1
(`Linearisation.u_margin` reports the distance to the limit).

Fixed point. With model mismatch, the nominal start is not an exact fixed
point: the MPC's model gravity is wrong, d settles at a non-zero value, and the
loop settles at a steady offset. It grows with the mismatch and with P1 ~ H_p^2:
up to 0.33 rad (6.7 mm of cable) at H_p = 40 with -50 % mass on the robot. The
default linearises at the nominal state. `fixed_point="newton"` first solves
G(x) = x by Newton's method with the same Jacobian (it finds the equilibrium
whether or not the loop is stable, which plain iteration of the map does not).
On the robot map (`sweeps/stability_robot.toml`, 4400 linearisations) the two
give rho equal to within 3.7e-5 in float32, and no variant changes side of 1.
The reason is that the operating point moves by at most a few millimetres of
pose. In float64 Newton reaches a residual of 1e-11, and rho moves by
8.1e-6 or less. In float32 Newton stalls at a residual of about 1e-3 from
rounding. Newton costs about 50 % more compile and seven times the run time,
so it is an option for checking, not the default. A velocity task or a moving
pendulum has no fixed point (with mismatch, the velocity offset drifts the
position), so Newton is refused there. The pendulum should not be linearised
at rest at all: the plant's Coulomb friction is smoothed by tanh(qd / 0.01
rad/s), so stiff at zero speed that the Jacobian depends on the speed built up
within one step.

Velocity tasks. A velocity loop does not regulate position: the n position
modes are marginal, with eigenvalues at 1, up to the weak dependence of the
gravity terms on the pose. The spectral radius leaves out the n eigenvalues
nearest 1 (`StabilityConfig.drop`; `rho_all` keeps every one).

The check. `validate` runs the nonlinear `rollout.rollout` (vmapped) for the
same variants, with quantisation on and off. By default it runs a 2 s hold of
the operating point, excited by 1e-6 rad of sensor noise so that an unstable
loop departs even from an exact equilibrium. `Metrics.diverged` alone is a
poor witness at a hold. The current limit bounds an unstable loop into a
limit cycle at the current limit (errors of 0.005-0.07 rad on the robot),
while a stable loop with mismatch reaches errors of up to 0.37 rad on its way
to its steady offset, so no error bound
separates the two. A run is therefore observed unstable when it diverged or when
its current sat at the limit in at least 10 % of the steps of its second
half. Confusion tables for both witnesses are written. With a kick
(`ValidationConfig.kick`, `--kick`, robot only) the hold starts a small
distance off its pose instead, without noise, and `growth_rate` reads the
per-step growth of the free response from the rollout's joint angles: a
number to set beside rho, not only its side of 1.

Plant axes. A variant may change the truth (payload.mass, plant.<field>), not
only the model. The operating point is built from the varied truth: the
plant's rest state and the holding current (payload weight included) that
preloads the PID's integrator and the MPC's last current. The PID's nominal
point is then an exact fixed point; the MPC's is not under an unmodelled
payload (its model gravity is short), so `sweeps/stability_robot_plant.toml`
linearises at the Newton fixed point, the offset hold.

Example:
    $ jaxmpc stability sweeps/stability_robot.toml               # map only
    $ jaxmpc stability sweeps/stability_robot.toml --validate hold
    >>> from jaxmpc import rollout as ro, stability as st
    >>> cfg = ro.LoopConfig(plant="pendulum", task="velocity", quantize=False)
    >>> lin = st.linearise(cfg, ro.default_scenario(cfg))
    >>> rho, lam = st.spectral_radius(lin.J, drop=1)
"""

from jaxmpc.core.quaternions import quat_log_local, quat_retract
from jaxmpc.plots.stability import map_axes, plot_map
from jaxmpc.stability.chart import controller_fields, from_tangent, to_tangent
from jaxmpc.stability.linear import (Linearisation, eigenvalues, linearise, one_step_map,
                                     operating_point, spectral_radius)
from jaxmpc.stability.map import stability_map
from jaxmpc.stability.points import OperatingPoint
from jaxmpc.stability.run import add_stability_arguments, main_stability, map_summary
from jaxmpc.stability.spec import (FIXED_POINTS, StabilityConfig, ValidationConfig,
                                   load_stability_spec)
from jaxmpc.stability.validate import (agreement_table, confusion, growth_rate, growth_table,
                                       hold_reference, validate)

__all__ = [
    "FIXED_POINTS", "Linearisation", "OperatingPoint", "StabilityConfig", "ValidationConfig",
    "add_stability_arguments", "agreement_table", "confusion", "controller_fields",
    "eigenvalues", "from_tangent", "growth_rate", "growth_table", "hold_reference",
    "linearise", "load_stability_spec",
    "main_stability", "map_axes", "map_summary", "one_step_map", "operating_point",
    "plot_map", "quat_log_local", "quat_retract", "spectral_radius", "stability_map",
    "to_tangent", "validate",
]
