"""Tuning specs (`jaxmpc tune SPEC`): the schema and its cross-field rules.

    [tune]        plant, task, controller, duration [s], quantize, dtype, checkpoint,
                  derivative, anti_windup, install (where --install copies the gains)
    [parameters]  tune (names), per_joint, initial ("starting" or a gains file), hp
    [loss]        sse, current, du, overshoot, divergence_penalty
    [objective]   kind ("mean" or "cvar"), alpha
    [variants]    grid, random, samples, seed: the variant vocabulary of
                  `jaxmpc.variants` (the same as a sweep's)
    [holdout]     the same; evaluated, never tuned on (default: [variants], seed + 1)
    [optimizer]   name, learning_rate, clip_norm, steps, starts, spread, seed,
                  options, reject_factor, schedule
    [hp_check]    range, tie_rtol       [evaluate]  compare_mpc, hp_range

Every error has the one shape of `jaxmpc.io.schema`, raised before anything compiles.
"""

from __future__ import annotations

import hashlib
import inspect
from dataclasses import dataclass
from pathlib import Path

from jaxmpc import pid, variants
from jaxmpc.io import fields as F
from jaxmpc.io.gains import Gains
from jaxmpc.io.schema import (Choice, Either, Flag, ListOf, Number, SpecError, Table, Text,
                              validate)
from jaxmpc.io.toml import parse_toml
from jaxmpc.plants import registry
from jaxmpc.rollout import LoopConfig
from jaxmpc.sweep.spec import plant_of
from jaxmpc.tuning.settings import DTYPES, OBJECTIVES, SCHEDULES, TUNABLE, optax_constructor


def _int_pair(default) -> ListOf:
    return ListOf(Number(1, 10_000, integer=True), min_len=2, max_len=2, default=default)


def schema(plant: str) -> Table:
    """The schema of a tuning spec for `plant`."""
    def variant_table(default):
        return Table(variants.schema(plant), default=default)

    return Table({
        "tune": Table({
            "plant": F.PLANT,
            "task": F.TASK,
            "controller": Choice(("mpc", "pid"), default="pid"),
            "duration": Number(0.0, 600.0, lo_open=True, unit="s"),
            "quantize": Flag(default=True),
            "dtype": Choice(DTYPES, default="float32"),
            "checkpoint": Flag(default=True),
            "derivative": Choice(pid.DERIVATIVE_MODES, default=None),
            "anti_windup": Choice(pid.ANTI_WINDUP_MODES, default=None),
            "install": Text(what="a path (relative to the spec) for --install", default=None),
        }),
        "parameters": Table({
            "tune": ListOf(Choice(TUNABLE), unique=True, default=None),
            "per_joint": Flag(default=True),
            "initial": Text(what="'starting' or a path to a gains .toml", default="starting"),
            "hp": Number(1.0, 1000.0, default=None),
        }, default={}),
        "loss": Table({
            "sse": Number(0.0, None, default=1.0),
            "current": Number(0.0, None, default=0.0),
            "du": Number(0.0, None, default=0.0),
            "overshoot": Number(0.0, None, default=0.0),
            "divergence_penalty": Number(0.0, None, lo_open=True, default=None),
        }, default={}),
        "objective": Table({
            "kind": Choice(OBJECTIVES, default="mean"),
            "alpha": Number(0.0, 1.0, lo_open=True, default=0.25),
        }, default={}),
        "variants": variant_table({}),
        "holdout": variant_table(None),
        "optimizer": Table({
            "name": Text(what="the name of an optax optimiser", default="adam"),
            "learning_rate": Number(0.0, 100.0, lo_open=True, default=0.05),
            "clip_norm": Number(0.0, None, default=1.0),
            "steps": Number(0, 1_000_000, integer=True, default=100),
            "starts": Number(1, 100_000, integer=True, default=1),
            "spread": Number(0.0, 10.0, default=0.3),
            "seed": Number(0, 2**31 - 1, integer=True, default=0),
            "options": Table(keys=lambda k: None, values=Either((Flag(), Number())), default={}),
            "reject_factor": Number(1.0, None, lo_open=True, default=3.0),
            "schedule": Choice(SCHEDULES, default="constant"),
        }, default={}),
        "hp_check": Table({"range": _int_pair(None),
                           "tie_rtol": Number(0.0, None, default=1e-3)}, default={}),
        "evaluate": Table({"compare_mpc": Flag(default=False),
                           "hp_range": _int_pair([1, 30])}, default={}),
    })


@dataclass(frozen=True)
class TuneSpec:
    """A validated tuning spec: `values` (section -> {key: value}), the variant
    sets, the starting gains (or None for STARTING_GAINS), and the text's digest."""

    path: Path
    values: dict
    digest: str
    variants: variants.VariantSpec
    holdout: variants.VariantSpec
    initial: Gains | None

    def __getitem__(self, section):
        return self.values[section]

    @property
    def cfg(self) -> LoopConfig:
        t = self.values["tune"]
        return LoopConfig(plant=t["plant"], task=t["task"], controller=t["controller"],
                          duration=float(t["duration"]), quantize=t["quantize"],
                          derivative=t["derivative"], anti_windup=t["anti_windup"],
                          sensor_noise=self.variants.has_noise or self.holdout.has_noise)


def _rules(v: dict, source: str) -> None:
    """The cross-field rules (each raises the one error shape)."""
    def fail(field, got, expected):
        raise SpecError(source, field, got, expected)

    t, p = v["tune"], v["parameters"]
    if p["tune"] is None:
        p["tune"] = ["hp"] if t["controller"] == "mpc" else (
            ["kp", "ki", "kd"] if t["task"] == "position" else ["kp", "ki"])
    names = p["tune"]
    if t["controller"] == "mpc" and names != ["hp"]:
        fail("parameters.tune", repr(names), "['hp'] for tune.controller = 'mpc'")
    if t["controller"] == "pid" and "hp" in names:
        fail("parameters.tune", repr(names), "gain names (hp needs tune.controller = 'mpc')")
    if p["hp"] is not None and t["controller"] != "mpc":
        fail("parameters.hp", repr(p["hp"]), "no value unless tune.controller = 'mpc'")
    if p["initial"] != "starting" and not p["initial"].endswith(".toml"):
        fail("parameters.initial", repr(p["initial"]), "'starting' or a path to a gains .toml")
    if round(t["duration"] / 2e-3) < 2:
        fail("tune.duration", repr(t["duration"]), "at least two control periods (4e-3 s)")
    opt = v["optimizer"]
    try:
        ctor = optax_constructor(opt["name"])
    except ValueError:
        fail("optimizer.name", repr(opt["name"]), "the name of an optax optimiser that takes "
             "a learning_rate (e.g. 'adam', 'sgd', 'lion')")
    params = inspect.signature(ctor).parameters
    for k in opt["options"]:
        if k not in params or k == "learning_rate":
            fail(f"optimizer.options.{k}", "an unknown option",
                 f"an option of optax.{opt['name']}: {', '.join(p for p in params if p != 'learning_rate')}")
    hp_max = LoopConfig().hp_max
    h = v["hp_check"]
    if h["range"] is None:
        h["range"] = [1, hp_max]
    for section, key in (("hp_check", "range"), ("evaluate", "hp_range")):
        lo, hi = v[section][key]
        if not lo <= hi <= hp_max:
            fail(f"{section}.{key}", repr([lo, hi]), f"[lo, hi] with 1 <= lo <= hi <= {hp_max}")
    if v["evaluate"]["compare_mpc"] and t["controller"] != "pid":
        fail("evaluate.compare_mpc", "true", "false unless tune.controller = 'pid'")


def load_spec(path: str | Path) -> TuneSpec:
    """Reads and validates a tuning spec TOML (before anything is compiled).

    Raises:
      SpecError (a ValueError): naming the file and the field, for an unknown
        section or key, a wrong type, a value out of range or an inconsistent
        combination.
    """
    path = Path(path)
    text = path.read_text()
    return parse_spec(parse_toml(text, path.name), path, text)


def parse_spec(tree: dict, path: str | Path = "<spec>.toml", text: str = "") -> TuneSpec:
    """Validates a parsed tuning-spec tree (`path` names it and anchors relative paths)."""
    path = Path(path)
    source = path.name
    plant = plant_of(tree, source, "tune")
    values = validate(tree, schema(plant), source)
    _rules(values, source)
    train = variants.parse(values["variants"], plant, source, "variants")
    hold_values = values["holdout"] or {**values["variants"], "seed": values["variants"]["seed"] + 1}
    holdout = variants.parse(hold_values, plant, source, "holdout")
    n = registry.get(plant).n_joints
    initial = None
    if values["parameters"]["initial"] != "starting":
        initial = F.pid_gains({**{k: None for k in F.PID_FIELDS},
                               "gains_file": values["parameters"]["initial"]}, n, source,
                              path.parent, where="parameters.initial")
    # The modes travel with the starting gains; [tune] may repeat them, not contradict them.
    modes = F.merge_modes({k: values["tune"][k] for k in ("derivative", "anti_windup")
                           if values["tune"][k] is not None}, [initial], source)
    values["tune"].update({"derivative": modes.get("derivative", "measurement"),
                           "anti_windup": modes.get("anti_windup", "clamp")})
    spec = TuneSpec(path, values, hashlib.sha256(text.encode()).hexdigest()[:16], train, holdout,
                    initial)
    try:
        spec.cfg  # LoopConfig's own checks, before anything is compiled
    except ValueError as e:
        raise SpecError(source, "tune", "an invalid loop", str(e)) from None
    return spec


__all__ = ["TuneSpec", "load_spec", "parse_spec", "schema"]
