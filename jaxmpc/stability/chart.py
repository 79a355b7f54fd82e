"""Local coordinates of the loop state around an operating point.

The LoopState is flattened as deviations from the operating point, except the
unit quaternions (a plant state's `quat` field, the robot's FK pose estimate),
which use local coordinates phi: q = quat_exp(phi) (x) q_op, and after the step
phi' = 2 vec(q' (x) conj(q_op)) / w (`core.quaternions.quat_log_local`; exact to
first order, which is all a Jacobian needs).

Left out, because they feed nothing back: the loop's copy of the last current (a
signal), the FK estimate under a controller without a model (the PID), and the
MPC's parallel model under disturbance = "prediction" (see `controller_fields`).
Robot: 36 states for the MPC (plant 12, encoder 6, controller 12, FK pose 6), 36
for the PID (plant 12, encoder 6, integrator, filtered derivative and last
measurement 18).

The chart reads the plant state's fields, not the plant's name: every field is
a plain difference, and a field called `quat` is a unit quaternion.
"""

from __future__ import annotations

from jaxmpc import rollout as ro
from jaxmpc.core.quaternions import quat_log_local, quat_retract

QUATERNION_FIELDS = ("quat",)


def controller_fields(cfg: ro.LoopConfig) -> tuple[str, ...]:
    """The controller-state fields that are dynamic states of the loop.

    The MPC's parallel model (par_pos, par_vel) feeds nothing back under
    disturbance = "prediction": it is a free double integrator of the model
    acceleration, whose eigenvalues sit at exactly 1 and would swamp the
    spectral radius, so it is held at its operating value. (Under "parallel"
    the unused y_pred only adds eigenvalues at 0, and so do the dead copies of
    the last current; they are kept.)
    """
    if cfg.controller == "pid":
        return ("integral", "deriv", "last")
    if cfg.disturbance == "prediction":
        return ("u_prev", "y_pred")
    return ("u_prev", "y_pred", "par_pos", "par_vel")


def _uses_pose(cfg: ro.LoopConfig, op: ro.LoopState) -> bool:
    """The FK pose estimate (position, quat) is a state: a model-based
    controller on a plant that has one."""
    return cfg.controller == "mpc" and len(op.pose) == 2


def to_tangent(cfg: ro.LoopConfig, state: ro.LoopState, op: ro.LoopState) -> dict:
    """Local coordinates (a dict of arrays) of `state` around `op`: plain
    differences, and for the quaternions (plant orientation and the FK pose
    estimate) phi = 2 vec(q (x) conj(q_op)) / w.

    Left out: LoopState.u_prev (a signal only), the FK estimate for the PID (it
    does not use it) and the dead parallel model (see `controller_fields`).
    """
    t = {}
    for name in state.plant._fields:
        x, x_op = getattr(state.plant, name), getattr(op.plant, name)
        t[f"plant.{name}"] = quat_log_local(x, x_op) if name in QUATERNION_FIELDS else x - x_op
    t["encoder.last_angle"] = state.encoder.last_angle - op.encoder.last_angle
    for f in controller_fields(cfg):
        t[f"ctrl.{f}"] = getattr(state.ctrl, f) - getattr(op.ctrl, f)
    if _uses_pose(cfg, op):
        t["pose.position"] = state.pose[0] - op.pose[0]
        t["pose.phi"] = quat_log_local(state.pose[1], op.pose[1])
    return t


def from_tangent(cfg: ro.LoopConfig, t: dict, op: ro.LoopState) -> ro.LoopState:
    """The LoopState at local coordinates `t` around `op` (inverse of `to_tangent`;
    the left-out leaves take their operating values)."""
    plant = op.plant._replace(**{
        name: quat_retract(t[f"plant.{name}"], getattr(op.plant, name))
        if name in QUATERNION_FIELDS else getattr(op.plant, name) + t[f"plant.{name}"]
        for name in op.plant._fields})
    encoder = op.encoder._replace(last_angle=op.encoder.last_angle + t["encoder.last_angle"])
    ctrl = op.ctrl._replace(**{f: getattr(op.ctrl, f) + t[f"ctrl.{f}"]
                               for f in controller_fields(cfg)})
    pose = op.pose
    if _uses_pose(cfg, op):
        pose = (op.pose[0] + t["pose.position"], quat_retract(t["pose.phi"], op.pose[1]))
    return op._replace(plant=plant, encoder=encoder, ctrl=ctrl, pose=pose)


__all__ = ["QUATERNION_FIELDS", "controller_fields", "from_tangent", "to_tangent"]
