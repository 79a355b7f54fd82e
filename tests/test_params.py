"""Parameter loading and validation (jaxmpc.params, pendulum/cable_robot.from_toml).

Each invalid-file case edits one line of a copy of the shipped TOML, writes it to
`tmp_path`, and checks that loading raises a ValueError naming the dotted field.
"""

from __future__ import annotations

import dataclasses
import re
import tomllib
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmpc import cable_robot, pendulum
from jaxmpc.core import pytree
from jaxmpc.io import schema

DATA = Path(pendulum.__file__).parent / "data"
LOADERS = {"pendulum.toml": pendulum.from_toml, "cable_robot.toml": cable_robot.from_toml}

# Loaded values are the TOML decimals rounded once to the default float dtype
# (float64 in the tests), so they must agree to float64 round-off.
VALUE_RTOL = 1e-15


def _text(name: str) -> str:
    return (DATA / name).read_text()


def _sub(text: str, pattern: str, repl: str) -> str:
    """Replaces exactly one regex match (multiline), so a typo in a case fails loudly."""
    new, n = re.subn(pattern, repl, text, count=0, flags=re.MULTILINE)
    assert n == 1, f"pattern {pattern!r} matched {n} times"
    return new


def _write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


# ------------------------------------------------------------------ valid files


def test_default_params_load_both_plants():
    pp = pendulum.default_params()
    rp = cable_robot.default_params()
    assert isinstance(pp, pendulum.PendulumParams)
    assert isinstance(rp, cable_robot.CableRobotParams)
    # Float fields are leaves of the default float dtype (float64 under conftest).
    for leaf in jax.tree_util.tree_leaves(pp) + jax.tree_util.tree_leaves(rp):
        assert leaf.dtype == jnp.float64
    # Static fields are Python ints (pytree metadata), not leaves, holding the
    # documented defaults (the shipped files have no [simulation] table).
    from jaxmpc.io.params import CABLE_ROBOT_FIELDS, PENDULUM_FIELDS

    def default(fields, key):
        return fields[key][1].default

    assert isinstance(pp.substeps, int)
    assert pp.substeps == default(PENDULUM_FIELDS, "simulation.substeps")
    assert isinstance(rp.substeps, int)
    assert rp.substeps == default(CABLE_ROBOT_FIELDS, "simulation.substeps")
    assert isinstance(rp.gyroscopic, int) and rp.gyroscopic == 1
    assert len(jax.tree_util.tree_leaves(pp)) == len(dataclasses.fields(pp)) - 2
    assert len(jax.tree_util.tree_leaves(rp)) == len(dataclasses.fields(rp)) - 3
    assert rp.b.shape == (6, 3) and rp.a_local.shape == (6, 3) and rp.inertia_diag.shape == (3,)
    # Experiment / trajectory tables.
    exp = pendulum.default_experiment()
    assert exp.velocity_steps.shape == (5,)
    traj = cable_robot.default_trajectory()
    assert traj.start.shape == (3,) and float(traj.duration) > 0


def test_default_values_match_toml():
    tree = tomllib.loads(_text("pendulum.toml"))
    pp = pendulum.default_params()
    np.testing.assert_allclose(float(pp.mass), tree["link"]["mass"], rtol=VALUE_RTOL)
    np.testing.assert_allclose(float(pp.inertia_pivot), tree["link"]["inertia_pivot"],
                               rtol=VALUE_RTOL)
    np.testing.assert_allclose(float(pp.coulomb_friction), tree["motor"]["coulomb_friction"],
                               rtol=VALUE_RTOL)
    # coulomb_velocity_scale is absent from the file: its documented default applies.
    np.testing.assert_allclose(float(pp.coulomb_velocity_scale), 1e-2, rtol=VALUE_RTOL)
    tree = tomllib.loads(_text("cable_robot.toml"))
    rp = cable_robot.default_params()
    np.testing.assert_allclose(np.asarray(rp.b), np.asarray(tree["frame"]["b"]), rtol=VALUE_RTOL)
    np.testing.assert_allclose(np.asarray(rp.a_local), np.asarray(tree["end_effector"]["a_local"]),
                               rtol=VALUE_RTOL)
    np.testing.assert_allclose(float(rp.pulley_radius), tree["actuators"]["pulley_radius"],
                               rtol=VALUE_RTOL)


@pytest.mark.parametrize("name", sorted(LOADERS))
def test_from_toml_unmodified_copy_equals_default(tmp_path, name):
    loaded = LOADERS[name](_write(tmp_path, name, _text(name)))
    default = (pendulum if name == "pendulum.toml" else cable_robot).default_params()
    assert jax.tree_util.tree_structure(loaded) == jax.tree_util.tree_structure(default)
    for a, b in zip(jax.tree_util.tree_leaves(loaded), jax.tree_util.tree_leaves(default)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_optional_simulation_table(tmp_path):
    text = _text("cable_robot.toml") + "\n[simulation]\nsubsteps = 7\ngyroscopic = 0\n"
    p = cable_robot.from_toml(_write(tmp_path, "cable_robot.toml", text))
    assert p.substeps == 7 and p.gyroscopic == 0
    text = _text("pendulum.toml") + "\n[simulation]\nsubsteps = 3\n"
    assert pendulum.from_toml(_write(tmp_path, "pendulum.toml", text)).substeps == 3


# ---------------------------------------------------------------- invalid files

# (file, regex matching exactly one line or fragment, replacement, field the message must name)
P, R = "pendulum.toml", "cable_robot.toml"
INVALID = [
    # missing fields
    (P, r"^mass = 0\.10.*$", "", "link.mass"),
    (P, r"^gravity = 9\.81$", "", "gravity"),
    (R, r"^pulley_radius = .*$", "", "actuators.pulley_radius"),
    (R, r"^mass = 0\.6 .*$", "", "end_effector.mass"),
    # unknown fields (in a known table, and in a table nobody owns)
    (P, r"^\[link\]$", "[link]\ncolour = 1.0", "link.colour"),
    (P, r"\Z", "\n[foo]\nbar = 1\n", "foo.bar"),
    (R, r"^\[actuators\].*$", "[actuators]\ngear_ratio = 3.0", "actuators.gear_ratio"),
    # non-finite values (TOML has nan, inf, -inf)
    (P, r"^mass = 0\.10", "mass = nan", "link.mass"),
    (P, r"^com_distance = 0\.225", "com_distance = inf", "link.com_distance"),
    (P, r"^viscous_friction = 1\.0e-4", "viscous_friction = -inf", "motor.viscous_friction"),
    (R, r"^pulley_radius = 0\.020", "pulley_radius = inf", "actuators.pulley_radius"),
    (R, r"\[-0\.7277,  0\.6106, 2\.0\]", "[nan,  0.6106, 2.0]", "frame.b"),
    (R, r"^inertia_diag = \[1\.2e-3,", "inertia_diag = [nan,", "end_effector.inertia_diag"),
    # negative / zero masses, non-positive inertias
    (P, r"^mass = 0\.10", "mass = -0.1", "link.mass"),
    (P, r"^mass = 0\.10", "mass = 0.0", "link.mass"),
    (R, r"^mass = 0\.6 ", "mass = -0.6 ", "end_effector.mass"),
    (P, r"^inertia_pivot = 6\.0e-3", "inertia_pivot = 0.0", "link.inertia_pivot"),
    (P, r"^inertia_pivot = 6\.0e-3", "inertia_pivot = -6.0e-3", "link.inertia_pivot"),
    (P, r"^rotor_inertia = 2\.0e-5", "rotor_inertia = -2.0e-5", "motor.rotor_inertia"),
    (R, r"^inertia_diag = \[1\.2e-3,", "inertia_diag = [0.0,", "end_effector.inertia_diag"),
    (R, r"^inertia_diag = \[1\.2e-3,", "inertia_diag = [-1.2e-3,", "end_effector.inertia_diag"),
    (R, r"^pulley_inertia = 4\.0e-5", "pulley_inertia = -4.0e-5", "actuators.pulley_inertia"),
    (R, r"^pulley_radius = 0\.020", "pulley_radius = 0.0", "actuators.pulley_radius"),
    # wrong shapes
    (R, r"^  \[ 0\.1650, -0\.9356, 2\.0\],\n", "", "frame.b"),             # 5 rows
    (R, r"\[-0\.7277,  0\.6106, 2\.0\]", "[-0.7277,  0.6106]", "frame.b"),  # ragged row
    (R, r"\[-0\.7277,  0\.6106, 2\.0\]", "[-0.7277,  0.6106, 2.0, 1.0]", "frame.b"),
    (R, r"^inertia_diag = \[1\.2e-3, 1\.2e-3, 2\.1e-3\]", "inertia_diag = 1.2e-3",
     "end_effector.inertia_diag"),
    (R, r"^  \[ 0\.1299, -0\.075, 0\.0\],\n\]", "]", "end_effector.a_local"),
    (P, r"^velocity_steps = \[.*\]", "velocity_steps = 3.0", "experiment.velocity_steps"),
    (P, r"^velocity_steps = \[.*\]", "velocity_steps = []", "experiment.velocity_steps"),
    # non-integer counts
    (P, r"^encoder_counts_per_rev = 65536", "encoder_counts_per_rev = 65536.5",
     "motor.encoder_counts_per_rev"),
    (R, r"^encoder_counts_per_rev = 8192", "encoder_counts_per_rev = 8192.25",
     "actuators.encoder_counts_per_rev"),
    (R, r"^encoder_counts_per_rev = 8192", "encoder_counts_per_rev = 0",
     "actuators.encoder_counts_per_rev"),
    (R, r"^horizon_velocity = 11", "horizon_velocity = 11.5", "trajectory.horizon_velocity"),
    (P, r"\Z", "\n[simulation]\nsubsteps = 2.5\n", "simulation.substeps"),
    (R, r"\Z", "\n[simulation]\nsubsteps = 0\n", "simulation.substeps"),
    (R, r"\Z", "\n[simulation]\ngyroscopic = 2\n", "simulation.gyroscopic"),
    # other ranges
    (R, r"^duration = 1\.0", "duration = 0.0", "trajectory.duration"),
    (P, r"^servo_rate_hz = 500\.0", "servo_rate_hz = 0.0", "servo_rate_hz"),
    # physical consistency: parallel-axis theorem, triangle inequality
    (P, r"^inertia_pivot = 6\.0e-3", "inertia_pivot = 5.0e-3", "link.inertia_pivot"),
    (R, r"^inertia_diag = \[1\.2e-3, 1\.2e-3, 2\.1e-3\]",
     "inertia_diag = [1.0e-3, 1.0e-3, 2.5e-3]", "end_effector.inertia_diag"),
    (R, r"^inertia_diag = \[1\.2e-3, 1\.2e-3, 2\.1e-3\]",
     "inertia_diag = [5.0e-3, 1.0e-3, 2.1e-3]", "end_effector.inertia_diag"),
]


def _case_id(case):
    return f"{case[0].split('.')[0]}-{case[3]}-{case[2].strip()[:24]}"


@pytest.mark.parametrize("name,pattern,repl,field", INVALID, ids=[_case_id(c) for c in INVALID])
def test_invalid_field_raises_value_error_naming_it(tmp_path, name, pattern, repl, field):
    path = _write(tmp_path, name, _sub(_text(name), pattern, repl))
    with pytest.raises(ValueError) as info:
        LOADERS[name](path)
    msg = str(info.value)
    # An unknown-field message lists every allowed field after "allowed fields are",
    # which would match any name: only the part before that list counts.
    head = msg.split("allowed fields are")[0]
    # The dotted name as a whole token (so "mass" does not match "link.mass").
    assert re.search(rf"(?<![\w.]){re.escape(field)}(?![\w.])", head), msg
    assert name in msg, msg  # and the file, so a sweep over many files is debuggable


@pytest.mark.parametrize("name,pattern,repl", [
    (P, r"^mass = 0\.10", "mass = = 0.10"),
    (P, r"^\[link\]$", "[link"),
    (R, r"^b = \[$", "b = [[["),
    (R, r"^duration = 1\.0 ", "duration = 1.0.0 "),
])
def test_invalid_toml_syntax_raises_value_error(tmp_path, name, pattern, repl):
    path = _write(tmp_path, name, _sub(_text(name), pattern, repl))
    with pytest.raises(ValueError, match=rf"{re.escape(name)}: not valid TOML"):
        LOADERS[name](path)


def test_missing_file_is_not_silently_defaulted(tmp_path):
    with pytest.raises(FileNotFoundError):
        pendulum.from_toml(tmp_path / "nope.toml")


# Known validation holes: "strict" loading (params.py docstring) should reject
# values that are not TOML numbers. numpy.asarray(x, dtype=float64) inside
# params.check_value silently converts the string "0.1" to 0.1 and the boolean
# true to 1.0, so these files load. strict=True: once fixed, these XPASS and
# fail, so whoever fixes it removes the marker.
NOT_NUMBERS = [
    (P, r"^mass = 0\.10", 'mass = "0.10"', "link.mass"),
    (P, r"^mass = 0\.10", "mass = true", "link.mass"),
    (R, r"\[-0\.7277,  0\.6106, 2\.0\]", '["-0.7277",  "0.6106", "2.0"]', "frame.b"),
]


@pytest.mark.parametrize("name,pattern,repl,field", NOT_NUMBERS,
                         ids=[_case_id(c) for c in NOT_NUMBERS])
def test_non_numeric_value_rejected(tmp_path, name, pattern, repl, field):
    path = _write(tmp_path, name, _sub(_text(name), pattern, repl))
    with pytest.raises(ValueError, match=re.escape(field)):
        LOADERS[name](path)


def test_experiment_not_a_table_raises_value_error(tmp_path):
    # A top-level key must come before the first table header; the real table is renamed.
    text = "experiment = 3\n" + _sub(_text(P), r"^\[experiment\]$", "[experiment_old]")
    with pytest.raises(ValueError, match="experiment"):
        pendulum.from_toml(_write(tmp_path, P, text))


# ------------------------------------------------------------ check_value unit


def test_check_value_reports_allowed_range():
    spec = schema.Number(0.0, 1e3, lo_open=True, unit="kg")
    np.testing.assert_array_equal(spec.check(0.5, "link.mass", "f.toml"), np.asarray(0.5))
    with pytest.raises(ValueError) as info:
        spec.check(-1.0, "link.mass", "f.toml")
    # The message names the field, the value and the allowed range with its unit.
    assert "link.mass" in str(info.value) and "-1.0" in str(info.value)
    assert "(0, 1000] kg" in str(info.value)
    with pytest.raises(ValueError, match="link.mass"):
        spec.check(1e4, "link.mass", "f.toml")  # above hi
    shaped = schema.Number(-1.0, 1.0, shape=(2, 3))
    with pytest.raises(ValueError, match=r"frame\.b: got .*; expected an array of shape \(2, 3\)"):
        shaped.check(np.zeros((3, 2)).tolist(), "frame.b", "f.toml")


def test_finite_positive():
    pytree.finite_positive("x", jnp.array([1.0, 2.0]))
    pytree.finite_positive("x", 0.0, allow_zero=True)
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="x"):
            pytree.finite_positive("x", bad)
    # Under tracing it cannot check, and must not raise.
    jax.jit(lambda v: (pytree.finite_positive("x", v), v)[1])(jnp.array(-1.0))
