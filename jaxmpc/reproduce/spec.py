"""The paper's experiment specs (`sweeps/paper/*.toml`): schema, validation, loading.

    name, figure, description, plant, task, controllers, duration, Ts,
    counts_per_rev, quantize, seed, settle_band
    [mpc]    Hp, disturbance, predictor, reference
    [pid]    gains_file (used when present, else the grid), derivative, anti_windup, tau_f
    [grid]   kp, ki, kd ([lo, hi] each), points, kd_zero, refine
    [quick]  duration, grid_points           (the --quick smoke version)
    [plot]   zoom ([t0, t1]), steady_after
    [variant] axis = value, in the vocabulary of `jaxmpc.variants` (default: the
             nominal plant), e.g. "payload.mass" = 0.1

Every field is typed and ranged through `jaxmpc.io.schema`; gains files are read by
`jaxmpc.io.gains.read_gains`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from jaxmpc import control, variants
from jaxmpc import rollout as ro
from jaxmpc.io import fields as F
from jaxmpc.io.gains import MODE_FIELDS, read_gains
from jaxmpc.io.schema import (REQUIRED, Choice, Flag, ListOf, Name, Number, SpecError, Table, Text,
                              did_you_mean, validate)
from jaxmpc.io.toml import read_toml
from jaxmpc.plants import registry

DEFAULT_SPECS_DIR = Path(__file__).resolve().parents[2] / "sweeps" / "paper"
SPEC_FILES = ("fig2_pendulum.toml", "fig4_robot_velocity.toml", "fig5_robot_position.toml")


@dataclass(frozen=True)
class GridSpec:
    """Log-spaced PID grid: [lo, hi] per gain, `points` values each (kd also 0
    when kd_zero), optional refinement around the best point."""

    kp: tuple[float, float]
    ki: tuple[float, float]
    kd: tuple[float, float]
    points: int = 5
    kd_zero: bool = True
    refine: bool = True


@dataclass(frozen=True)
class ExperimentSpec:
    """One of the paper's experiments (a validated `sweeps/paper/*.toml`).

    Attributes:
      name, figure, description: labels.
      plant: "pendulum" or "cable_robot"; task: "velocity" or "position".
      controllers: ("mpc", "pid").
      duration: simulated time [s]; Ts: control period [s].
      counts_per_rev: encoder resolution [counts/rev]; quantize: quantise the encoders.
      seed: PRNG seed (sensor noise; zero noise by default).
      settle_band: |error| band of the settling time [rad or rad/s], or None
        for the rollout's default (0.02 rad, 0.5 rad/s).
      Hp: the paper's MPC prediction horizon [samples]; disturbance, predictor,
        reference: see `control.mpc_controller` (used without a tuned MPC file).
      gains_file: tuned PID gains (resolved path) or None; derivative,
        anti_windup, tau_f: PID modes and filter for the grid search.
      grid: GridSpec.
      quick_duration [s], quick_grid_points: the --quick smoke version.
      zoom: (t0, t1) [s] window of the end-of-move zoom (Fig. 6), or None.
      steady_after: [s] after each reference step, start of the "steady" part
        used for the pendulum's sinusoidal-error fit.
      source: the spec file.
      variant: [variant] axis values (`jaxmpc.variants`).
      mpc_gains_file: tuned MPC settings (resolved path: H_p, lambda, H_c,
        reference, d-estimator) or None; used instead of Hp and the modes above.
    """

    name: str
    figure: str
    description: str
    plant: str
    task: str
    controllers: tuple[str, ...]
    duration: float
    Ts: float
    counts_per_rev: int
    quantize: bool
    seed: int
    settle_band: float | None
    Hp: float
    disturbance: str
    predictor: str
    reference: str
    gains_file: Path | None
    derivative: str
    anti_windup: str
    tau_f: float
    grid: GridSpec
    quick_duration: float
    quick_grid_points: int
    zoom: tuple[float, float] | None
    steady_after: float
    source: str = ""
    variant: dict = dataclasses.field(default_factory=dict)
    mpc_gains_file: Path | None = None

    @property
    def n_joints(self) -> int:
        return registry.get(self.plant).n_joints


def _with_default(field, default):
    return dataclasses.replace(field, default=default)


def _pair(lo_open: bool, default=None) -> ListOf:
    """[lo, hi]: two numbers (> 0 when lo_open); lo <= hi is checked by `_bounds`."""
    return ListOf(Number(0.0 if lo_open else None, None, lo_open=lo_open), min_len=2, max_len=2,
                  default=default)


SCHEMA = Table({
    "name": Name(),
    "figure": Text(default=""),
    "description": Text(default=""),
    "plant": F.PLANT,
    "task": F.TASK,
    "controllers": ListOf(Choice(ro.CONTROLLERS), min_len=2, max_len=2, unique=True),
    "duration": Number(0.0, 1e4, lo_open=True, unit="s"),
    "Ts": Number(0.0, 1.0, lo_open=True, unit="s", default=2e-3),
    "counts_per_rev": Number(1, 2**32, integer=True),
    "quantize": Flag(default=True),
    "seed": Number(0, 2**31 - 1, integer=True, default=0),
    "settle_band": Number(0.0, 1e4, lo_open=True, default=None),
    "mpc": Table({
        "gains_file": Text(what="a path to a tuned MPC gains TOML (relative to the spec)",
                           default=None),
        "Hp": Number(1.0, float(ro.LoopConfig().hp_max)),
        "disturbance": Choice(control.DISTURBANCE_MODES, default="prediction"),
        "predictor": _with_default(F.LOOP_FIELDS["predictor"], "published"),
        "reference": Choice(control.REFERENCE_MODES, default="linear"),
    }),
    "pid": Table({
        "gains_file": Text(what="a path to a gains TOML (relative to the spec)", default=None),
        "derivative": _with_default(F.LOOP_FIELDS["derivative"], "measurement"),
        "anti_windup": _with_default(F.LOOP_FIELDS["anti_windup"], "clamp"),
        "tau_f": Number(0.0, 10.0, unit="s", default=0.0),
    }, default={}),
    "grid": Table({
        "kp": _pair(True, REQUIRED), "ki": _pair(True, REQUIRED), "kd": _pair(True, REQUIRED),
        "points": Number(1, 50, integer=True, default=5),
        "kd_zero": Flag(default=True),
        "refine": Flag(default=True),
    }),
    "quick": Table({
        "duration": Number(0.0, 1e4, lo_open=True, unit="s", default=None),
        "grid_points": Number(1, 50, integer=True, default=2),
    }, default={}),
    "variant": Table(keys=lambda k: None, values=Number(), default={}),
    "plot": Table({
        "zoom": _pair(False),
        "steady_after": Number(0.0, 1e4, unit="s", default=0.5),
    }, default={}),
})
"""The experiment spec (see the module docstring)."""


def _bounds(values: list, source: str, where: str) -> tuple[float, float]:
    lo, hi = float(values[0]), float(values[1])
    if hi < lo:
        raise SpecError(source, where, repr(values), "[lo, hi] with lo <= hi")
    return lo, hi


def parse_spec(tree: dict, source: str = "<spec>", base_dir: Path | None = None) -> ExperimentSpec:
    """Validates a parsed experiment spec; see `load_spec`."""
    v = validate(tree, SCHEMA, source)
    m, p, g, q, pl = v["mpc"], v["pid"], v["grid"], v["quick"], v["plot"]
    gains_file, mpc_gains_file = (None if t["gains_file"] is None
                                  else F.resolve_path(t["gains_file"], base_dir) for t in (p, m))
    grid = GridSpec(*(_bounds(g[k], source, f"grid.{k}") for k in ("kp", "ki", "kd")),
                    g["points"], g["kd_zero"], g["refine"])
    duration = float(v["duration"])
    quick_duration = duration if q["duration"] is None else min(duration, q["duration"])
    zoom = None if pl["zoom"] is None else _bounds(pl["zoom"], source, "plot.zoom")
    allowed = variants.parameter_names(v["plant"])
    for axis, value in v["variant"].items():
        if axis not in allowed:
            raise SpecError(source, f"variant.{axis}", repr(axis),
                            f"an axis name for {v['plant']}: {', '.join(allowed)}"
                            f"{did_you_mean(axis, allowed)}")
        Number(*variants.axis_range(axis)).check(value, f"variant.{axis}", source)
    return ExperimentSpec(
        v["name"], v["figure"], v["description"], v["plant"], v["task"], tuple(v["controllers"]),
        duration, float(v["Ts"]), v["counts_per_rev"], v["quantize"], v["seed"],
        v["settle_band"], float(m["Hp"]), m["disturbance"], m["predictor"], m["reference"],
        gains_file, p["derivative"], p["anti_windup"], float(p["tau_f"]), grid, quick_duration,
        q["grid_points"], zoom, float(pl["steady_after"]), source, dict(v["variant"]),
        mpc_gains_file)


def load_spec(path: str | Path) -> ExperimentSpec:
    """Reads and validates one experiment spec (nothing is compiled).

    Raises:
      SpecError (a ValueError): "<file>: <field>: got ...; expected ...", for an
        unknown key, a missing or mistyped value, or a value out of range.
    """
    path = Path(path)
    tree, _ = read_toml(path)
    return parse_spec(tree, path.name, base_dir=path.parent)


def load_specs(specs_dir: str | Path = DEFAULT_SPECS_DIR) -> list[ExperimentSpec]:
    """The three paper specs from `specs_dir` (in SPEC_FILES order: Figs. 2, 4, 5),
    all validated before any runs."""
    specs_dir = Path(specs_dir)
    missing = [f for f in SPEC_FILES if not (specs_dir / f).exists()]
    if missing:
        raise FileNotFoundError(f"{specs_dir}: missing experiment spec(s) {missing}")
    return [load_spec(specs_dir / f) for f in SPEC_FILES]


def load_gains_file(path: str | Path, n: int) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """Tuned PID gains from a gains file (`io.gains.read_gains`, other tables and
    keys ignored).

    Returns:
      ({kp, ki, kd, tau_f, kb}: (n,) float64 arrays, {mode: value} for the modes
      the file sets).
    Raises:
      SpecError (a ValueError): naming the file and the field.
    """
    gains = read_gains(path, n, ignore_unknown=True)
    if gains.pid is None:
        raise SpecError(Path(path).name, "pid", "nothing (no [pid] table)",
                        "a [pid] table with kp, ki, kd")
    return gains.pid, {k: getattr(gains, k) for k in MODE_FIELDS if getattr(gains, k) is not None}


__all__ = [
    "DEFAULT_SPECS_DIR",
    "SCHEMA",
    "SPEC_FILES",
    "ExperimentSpec",
    "GridSpec",
    "load_gains_file",
    "load_spec",
    "load_specs",
    "parse_spec",
]
