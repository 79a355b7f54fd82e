"""Every field of every input kind, table-driven from the schemas themselves.

For each kind (sweep, tune, stability and reproduce specs, both parameter files,
gains files), every field the schema declares gets a wrong type, each out-of-range
value its range implies, and, when required, its removal; every table gets an
unknown key. Each case must end in the one error shape,
"<file>: <field>: got ...; expected ...", naming that field, before any closed loop
is built. A hypothesis test then fuzzes each parser with random mutations: nothing
may come out but a result or that error.
"""

import copy
import json
import re
from pathlib import Path

import jax
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from jaxmpc import reproduce, rollout, stability, sweep, tuning
from jaxmpc.io import gains as gains_io
from jaxmpc.io import params as params_io
from jaxmpc.io.schema import (REQUIRED, Choice, Either, Flag, ListOf, Number, SpecError,
                              Table, Text, nested)
from jaxmpc.io.toml import parse_toml

ROOT = Path(__file__).resolve().parents[1]

SWEEP = """
[sweep]
name = "tiny"
plant = "cable_robot"
task = "position"
duration = 0.2
controllers = ["mpc", "pid"]
samples = 2
seed = 3
chunk_size = 4
[grid]
Hp = [2, 6]
"model.mass" = [-0.3, 0.2]
[random]
"payload.mass" = { dist = "uniform", low = 0.0, high = 0.05 }
[pid]
kp = 1.0
ki = 2.0
kd = 0.1
[mpc]
Hp = 14.0
lam = 0.0
[loop]
quantize = true
fk_iterations = 3
"""

TUNE = """
[tune]
plant = "pendulum"
task = "velocity"
controller = "pid"
duration = 0.5
[parameters]
tune = ["kp", "ki"]
[variants]
seed = 0
[variants.grid]
"payload.mass" = [0.0, 0.05]
[optimizer]
name = "adam"
steps = 2
"""


def _q(text: str) -> str:
    """A TOML basic string (JSON's escapes are TOML's; DEL must be escaped too)."""
    return json.dumps(text, ensure_ascii=False).replace("\x7f", "\\u007f")


def _toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v) if v == v and abs(v) != float("inf") else ("nan" if v != v else
                                                                  ("inf" if v > 0 else "-inf"))
    if isinstance(v, str):
        return _q(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_q(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(v)


def to_toml(tree: dict, prefix: str = "") -> str:
    """A small nested TOML writer for the test trees (scalars first, then tables)."""
    lines, tables = [], []
    for k, v in tree.items():
        if isinstance(v, dict):
            tables.append((k, v))
        else:
            lines.append(f"{_q(k)} = {_toml_value(v)}")
    text = "\n".join(lines) + "\n"
    for k, v in tables:
        name = f"{prefix}{_q(k)}"
        text += f"\n[{name}]\n" + to_toml(v, name + ".")
    return text


def _file(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    return path


def _stability(tmp_path, tree):
    return stability.load_stability_spec(_file(tmp_path, "stability.toml", to_toml(tree)))


KINDS = {
    # kind: (valid text, schema of it, loader(tmp_path, tree))
    "sweep": (SWEEP, lambda: sweep.spec.schema("cable_robot"),
              lambda tmp, tree: sweep.parse_spec(tree, source="spec.toml", base_dir=tmp)),
    "tune": (TUNE, lambda: tuning.spec.schema("pendulum"),
             lambda tmp, tree: tuning.spec.parse_spec(tree, tmp / "tune.toml")),
    "stability": (SWEEP + "\n[stability]\nphase = 0.0\n",
                  lambda: Table({**sweep.spec.schema("cable_robot").fields,
                                 "stability": stability.spec.SCHEMA}),
                  _stability),
    "reproduce": ((ROOT / "sweeps/paper/fig2_pendulum.toml").read_text(),
                  lambda: reproduce.spec.SCHEMA,
                  lambda tmp, tree: reproduce.spec.parse_spec(tree, "fig.toml", ROOT / "sweeps/paper")),
    "pendulum": ((ROOT / "jaxmpc/data/pendulum.toml").read_text(),
                 lambda: nested({k: f for k, (_, f) in {
                     **params_io.PENDULUM_FIELDS, **params_io.PENDULUM_EXPERIMENT_FIELDS}.items()}),
                 lambda tmp, tree: params_io.parse_plant_tree("pendulum", tree, "p.toml")),
    "cable_robot": ((ROOT / "jaxmpc/data/cable_robot.toml").read_text(),
                    lambda: nested({k: f for k, (_, f) in {
                        **params_io.CABLE_ROBOT_FIELDS, **params_io.TRAJECTORY_FIELDS}.items()}),
                    lambda tmp, tree: params_io.parse_plant_tree("cable_robot", tree, "r.toml")),
    "gains": ((ROOT / "sweeps/paper/tuned_pid_robot_velocity.toml").read_text(),
              lambda: gains_io.SCHEMA,
              lambda tmp, tree: gains_io.parse_gains(tree, "g.toml", 6)),
}

DELETE = object()


def _bad_types(field):
    if isinstance(field, Number):
        return ["a string", True]
    if isinstance(field, (Choice, Text)):
        return [3]
    if isinstance(field, Flag):
        return ["yes", 1]
    if isinstance(field, ListOf):
        return [{"a": 1}]
    if isinstance(field, Either):
        return ["a string"]
    if isinstance(field, Table):
        return [3.5]
    return []


def _out_of_range(field):
    if isinstance(field, Number) and not field.shape:
        out = []
        if field.lo is not None:
            out.append(field.lo if field.lo_open else field.lo - 1)
        if field.hi is not None:
            out.append(field.hi if field.hi_open else field.hi + 1)
        if field.integer and (field.hi is None or field.hi - (field.lo or 0) >= 2):
            out.append((field.lo or 0) + 1.5)
        out.append(float("nan"))
        return out
    if isinstance(field, Number):
        return [[0.0]]  # wrong shape
    if isinstance(field, Choice):
        return ["zz_not_a_choice"]
    if isinstance(field, ListOf):
        out = [] if field.min_len == 0 else [[]]
        if field.max_len is not None:
            out.append([_sample(field.item)] * (field.max_len + 1))
        return out
    return []


def _sample(field):
    if isinstance(field, Number):
        return field.lo if field.lo is not None else 1
    if isinstance(field, Choice):
        return field.options[0]
    return 1


def _cases(kind):
    text, schema, _ = KINDS[kind]
    tree = parse_toml(text, kind)
    out = []

    def walk(table: Table, path: tuple, present: dict | None):
        out.append((kind, path + ("zz_unknown_key",), 1, ".".join(path + ("zz_unknown_key",))))
        for key, field in table.fields.items():
            p = path + (key,)
            dotted = ".".join(p)
            here = present.get(key) if isinstance(present, dict) else None
            for v in _bad_types(field) + _out_of_range(field):
                out.append((kind, p, v, dotted))
            if field.default is REQUIRED and here is not None:
                out.append((kind, p, DELETE, dotted))
            if isinstance(field, Table) and field.keys is None and field.fields:
                walk(field, p, here if isinstance(here, dict) else {})

    walk(schema(), (), tree)
    return out


CASES = [c for kind in KINDS for c in _cases(kind)]


def _mutate(tree, path, value):
    tree = copy.deepcopy(tree)
    node = tree
    for part in path[:-1]:
        if not isinstance(node.get(part), dict):
            node[part] = {}
        node = node[part]
    if value is DELETE:
        node.pop(path[-1], None)
    else:
        node[path[-1]] = value
    return tree


@pytest.fixture
def no_loop(monkeypatch):
    """Validation must finish before any closed loop is built or compiled."""
    def refuse(*a, **k):
        raise AssertionError("a closed loop was built during validation")

    monkeypatch.setattr(rollout, "rollout", refuse)
    monkeypatch.setattr(jax, "jit", refuse)


SHAPE = re.compile(r"^[^:\n]+: [^\n]+: got .+; expected .+", re.S)


@pytest.mark.parametrize("kind", list(KINDS))
def test_the_valid_file_of_each_kind_loads(tmp_path, kind, no_loop):
    text, _, load = KINDS[kind]
    assert load(tmp_path, parse_toml(text, kind)) is not None


@pytest.mark.parametrize("kind,path,value,field", CASES,
                         ids=[f"{c[0]}:{c[3]}={c[2] if c[2] is not DELETE else 'missing'!r}"
                              for c in CASES])
def test_every_bad_field_gets_the_one_error_shape(tmp_path, kind, path, value, field, no_loop):
    text, _, load = KINDS[kind]
    tree = _mutate(parse_toml(text, kind), path, value)
    with pytest.raises(SpecError) as info:
        load(tmp_path, tree)
    err = info.value
    assert SHAPE.match(str(err)), str(err)
    assert err.field == field or err.field.startswith((field + ".", field + "[")), (
        f"{err.field!r} named instead of {field!r}: {err}")


def test_there_are_cases_for_every_kind():
    counts = {kind: sum(1 for c in CASES if c[0] == kind) for kind in KINDS}
    assert all(n >= 10 for n in counts.values()), counts
    assert len(CASES) > 400


TEXT = st.text(st.characters(blacklist_categories=("Cs",)), max_size=10)  # TOML-encodable
SCALARS = st.booleans() | st.integers(-10**12, 10**12) | st.floats(allow_nan=True) | TEXT
VALUES = st.recursive(SCALARS, lambda inner: st.lists(inner, max_size=4)
                      | st.dictionaries(TEXT, inner, max_size=3), max_leaves=8)


def _paths(tree, prefix=()):
    for k, v in tree.items():
        yield prefix + (k,)
        if isinstance(v, dict):
            yield from _paths(v, prefix + (k,))


@pytest.mark.parametrize("kind", list(KINDS))
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_fuzzed_files_give_a_result_or_the_one_error(tmp_path, kind, data):
    text, _, load = KINDS[kind]
    tree = parse_toml(text, kind)
    for _ in range(data.draw(st.integers(1, 3))):
        new_key = st.just((data.draw(TEXT),))
        paths = list(_paths(tree))  # empty once earlier draws deleted every table
        path = data.draw((st.sampled_from(paths) | new_key) if paths else new_key)
        tree = _mutate(tree, path, data.draw(VALUES | st.just(DELETE)))
    try:
        load(tmp_path, tree)
    except SpecError as err:
        assert SHAPE.match(str(err)), str(err)
