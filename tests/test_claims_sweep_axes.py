"""The sweep-axis reference: every dynamic axis name reaches its field.

For every name in `jaxmpc.sweep.parameter_names(plant)`, a one-variant spec
with that axis is parsed and built by `jaxmpc.sweep.build_scenario`, and the
whole scenario (every leaf of plant, model, MPC and sensor parameters) is
compared with one built by hand with `dataclasses.replace` on the default
parameters. So an axis that reaches the wrong field, or also changes another
one, fails here. No rollout is run.

Payload (the unified meaning, issue 15 / the lead's payload unification):
  pendulum: a point mass m_p at the link tip (L = 0.30 m) plus its own
    inertia I_p about its centre: mass += m_p,
    com_distance = (m l_c + m_p L) / (m + m_p), inertia_pivot += I_p + m_p L^2;
  robot: mass += m_p and inertia_diag += I_p (at the platform's CoM).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmpc import cable_robot, pendulum, sweep
from jaxmpc import rollout as ro

# Built by the same float64 products on both sides (p * (1 + v), sums):
# equal up to the order of one or two roundings.
RTOL = 1e-14
PENDULUM_TIP = 0.30  # [m] link length: where the pendulum's point payload sits
REL = 0.3  # relative error used for every model.* / plant.* axis
VALUES = {"Hp": 7.0, "model.geometry_mm": 2.0, "payload.mass": 0.2, "payload.inertia": 1e-3,
          "payload.known": 1.0, "sensor.counts_per_rev": 4096.0, "sensor.noise_std": 1e-4}
TASK = {"pendulum": "velocity", "cable_robot": "position"}


def _relative_field(plant, name):
    return "inertia_diag" if plant == "cable_robot" and name == "inertia" else name


def _payload(plant, p, mass, inertia):
    if plant == "pendulum":
        L = PENDULUM_TIP
        m = p.mass + mass
        return dataclasses.replace(p, mass=m, com_distance=(p.mass * p.com_distance + mass * L) / m,
                                   inertia_pivot=p.inertia_pivot + inertia + mass * L**2)
    return dataclasses.replace(p, mass=p.mass + mass, inertia_diag=p.inertia_diag + inertia)


def _built(plant, axes: dict):
    tree = {"sweep": dict(name="axis", plant=plant, task=TASK[plant], duration=0.1,
                          controllers=["mpc"]),
            "grid": {k: [v] for k, v in axes.items()}}
    spec = sweep.parse_spec(tree)
    table = sweep.variant_table(spec)
    assert spec.n_variants == 1
    cfg = ro.LoopConfig(plant=plant, task=TASK[plant], controller="mpc", duration=0.1)
    base = sweep.base_scenario(spec, cfg)
    values = {k: jnp.asarray(np.asarray(v)[0]) for k, v in table.items()}
    return base, sweep.build_scenario(spec, cfg, base, values)


def _expected(plant, base, axes: dict):
    """(plant, model, Hp, counts, noise) by hand from the defaults."""
    truth = base.plant
    model = None
    hp, counts, noise = base.mpc.Hp, base.sensor.counts_per_rev, base.sensor.noise_std
    for name, v in axes.items():
        if name.startswith("plant."):
            f = _relative_field(plant, name[len("plant."):])
            truth = dataclasses.replace(truth, **{f: getattr(truth, f) * (1 + v)})
    model = truth
    for name, v in axes.items():
        if name.startswith("model.") and name != "model.geometry_mm":
            f = _relative_field(plant, name[len("model."):])
            model = dataclasses.replace(model, **{f: getattr(model, f) * (1 + v)})
    pm, pi = axes.get("payload.mass", 0.0), axes.get("payload.inertia", 0.0)
    known = axes.get("payload.known", 0.0)
    if pm or pi:
        truth = _payload(plant, truth, pm, pi)
        if known:
            model = _payload(plant, model, pm, pi)
    hp = axes.get("Hp", hp)
    counts = axes.get("sensor.counts_per_rev", counts)
    noise = axes.get("sensor.noise_std", noise)
    return truth, model, hp, counts, noise


def _cases():
    out = []
    for plant in ("pendulum", "cable_robot"):
        for name in sweep.parameter_names(plant):
            axes = {name: VALUES.get(name, REL)}
            if name == "payload.known":  # known only matters with a payload
                axes.update({"payload.mass": VALUES["payload.mass"],
                             "payload.inertia": VALUES["payload.inertia"]})
            out.append(pytest.param(plant, name, axes, id=f"{plant}-{name}"))
    return out


def _assert_tree_close(got, want, what):
    g, w = jax.tree_util.tree_leaves_with_path(got), jax.tree_util.tree_leaves(want)
    assert len(g) == len(w), what
    for (path, a), b in zip(g, w):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=RTOL, atol=0,
                                   err_msg=f"{what}{jax.tree_util.keystr(path)}")


@pytest.mark.parametrize("plant,name,axes", _cases())
def test_axis_reaches_its_field(plant, name, axes):
    base, sc = _built(plant, axes)
    truth, model, hp, counts, noise = _expected(plant, base, axes)
    if name == "model.geometry_mm":
        # offsets along a fixed unit-RMS pattern of the 12 attachment points
        da = np.asarray(sc.model.a_local - base.model.a_local)
        db = np.asarray(sc.model.b - base.model.b)
        off = np.concatenate([da, db])
        np.testing.assert_allclose(np.sqrt(np.mean(off**2)), 1e-3 * axes[name], rtol=1e-12)
        model = dataclasses.replace(model, a_local=sc.model.a_local, b=sc.model.b)
    _assert_tree_close(sc.plant, truth, "plant")
    _assert_tree_close(sc.model, model, "model")
    np.testing.assert_allclose(sc.mpc.Hp, hp, rtol=0)
    np.testing.assert_allclose(sc.sensor.counts_per_rev, counts, rtol=0)
    np.testing.assert_allclose(sc.sensor.noise_std, noise, rtol=0)
    # everything else is the base scenario's
    _assert_tree_close((sc.reference, sc.pid, sc.mpc.Q, sc.mpc.lam),
                       (base.reference, base.pid, base.mpc.Q, base.mpc.lam), "rest")
    # and the axis changed something (no axis is silently ignored)
    changed = [not np.allclose(np.asarray(a), np.asarray(b), rtol=0, atol=0) for a, b in zip(
        jax.tree_util.tree_leaves((sc.plant, sc.model, sc.mpc.Hp, sc.sensor)),
        jax.tree_util.tree_leaves((base.plant, base.model, base.mpc.Hp, base.sensor)))]
    assert any(changed), name


def test_every_axis_name_is_covered():
    """A new axis name needs an expectation here (or a relative field)."""
    for plant in ("pendulum", "cable_robot"):
        p = pendulum.default_params() if plant == "pendulum" else cable_robot.default_params()
        for name in sweep.parameter_names(plant):
            if name in VALUES:
                continue
            side, f = name.split(".", 1)
            assert side in ("model", "plant"), name
            assert hasattr(p, _relative_field(plant, f)), name
