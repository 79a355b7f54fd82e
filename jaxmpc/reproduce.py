"""The seed paper's experiments, run with one command (`jaxmpc reproduce`).

Reads the experiment specs in `sweeps/paper/` (fig2_pendulum.toml,
fig4_robot_velocity.toml, fig5_robot_position.toml), runs each experiment under
the closed-form MPC and under a PID, and writes to the output folder
(default `results/paper/`):

  fig2_pendulum.png        Fig. 2: pendulum speed under velocity steps, MPC vs PID.
  fig4_robot_velocity.png  Fig. 4: robot joint-velocity error and currents.
  fig5_robot_position.png  Fig. 5: robot joint-position error and currents.
  fig6_pid_overshoot.png   Fig. 6: one motor's position at the end of the move.
  table.md                 the results table, Table I and the findings (also printed).
  experiments.csv, timing.csv, summary.json   the same numbers, machine-readable.

Fairness (paper-notes item 9 and "Start of a run"), all enforced by
`jaxmpc.rollout`: both controllers start at rest in their steady holding state
(PID integrator preloaded with the holding current, MPC with d = 0); the MPC
laws are fed r = theta_ref(t_{k+1}); the PID compares the measurement at t_k
with theta_ref(t_k); the metrics compare the true state at t_k with
theta_ref(t_k). The encoders are quantised (counts from the spec).

PID gains. For each experiment, `[pid] gains_file` (relative to the spec) is
used when it exists: a TOML file with a `[pid]` table holding kp, ki, kd and
optionally tau_f, kb (a number or one per joint) and optionally the modes
`derivative` / `anti_windup`; other keys are ignored. Otherwise the gains come
from a grid search on the paper's criterion, the summed squared joint error
over the trajectory (`Metrics.sse`): one vmapped rollout over the Cartesian
product of log-spaced kp, ki and kd values (kd also 0), shared by all joints;
diverged variants, and robot variants whose minimum cable tension is negative
(a cable would have to push: the rigid-cable plant is invalid there), are
excluded. With `refine = true` a second grid of the same
size spans one coarse step either side of the best point. The table records
which source each PID's gains came from.

Table I: the median (and mean) wall time of one jitted control step for one
robot, float32, called from Python with `block_until_ready`, after warm-up:
PID; PD (the same function with Ki = 0, as the paper's PD is the PID without
its integrator); velocity MPC and position MPC, each including the forward
kinematics (Newton, warm-started) and the model terms (M, h_N). A trivial
jitted call is timed too: it is the dispatch floor under every number.

Findings (computed by `findings`, rules stated there): (1) the pendulum's
gravity-driven sinusoidal error, (2) smoothness of the control (RMS of du),
(3) overshoot at the end of the move.

Example:
    $ jaxmpc reproduce --out results/paper
    $ jaxmpc reproduce --quick --out /tmp/smoke     # short smoke version
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import datetime
import itertools
import json
import os
import platform
import time
import tomllib
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxmpc import cable_robot, control, pid, references
from jaxmpc import rollout as ro

DEFAULT_SPECS_DIR = Path(__file__).resolve().parents[1] / "sweeps" / "paper"
SPEC_FILES = ("fig2_pendulum.toml", "fig4_robot_velocity.toml", "fig5_robot_position.toml")
PAPER_TIMING_US = {"pid": 506.0, "pd": 209.0, "velocity_mpc": None, "position_mpc": 281.0}

# Quick mode compiles with XLA's CPU optimisation off (about 6x faster to
# compile the robot loop, same results to ~1e-5 relative); the full run and
# every timing of the full run use the default compiler options.
_FAST_COMPILE = {"xla_backend_optimization_level": 0, "xla_cpu_use_fusion_emitters": False}


# ------------------------------------------------------------------ specs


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
      Hp: MPC prediction horizon [samples]; disturbance, predictor, reference:
        see `control.mpc_controller`.
      gains_file: tuned PID gains (resolved path) or None; derivative,
        anti_windup, tau_f: PID modes and filter for the grid search.
      grid: GridSpec.
      quick_duration [s], quick_grid_points: the --quick smoke version.
      zoom: (t0, t1) [s] window of the end-of-move zoom (Fig. 6), or None.
      steady_after: [s] after each reference step, start of the "steady" part
        used for the pendulum's sinusoidal-error fit.
      source: the spec file.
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

    @property
    def n_joints(self) -> int:
        return 1 if self.plant == "pendulum" else cable_robot.N_CABLES


_NUM = (int, float)
# key -> (types, required, default); sub-tables are dicts of the same.
_SCHEMA: dict[str, Any] = {
    "name": (str, True, None),
    "figure": (str, False, ""),
    "description": (str, False, ""),
    "plant": (str, True, None),
    "task": (str, True, None),
    "controllers": (list, True, None),
    "duration": (_NUM, True, None),
    "Ts": (_NUM, False, 2e-3),
    "counts_per_rev": (int, True, None),
    "quantize": (bool, False, True),
    "seed": (int, False, 0),
    "settle_band": (_NUM, False, None),
    "mpc": {
        "Hp": (_NUM, True, None),
        "disturbance": (str, False, "prediction"),
        "predictor": (str, False, "published"),
        "reference": (str, False, "linear"),
    },
    "pid": {
        "gains_file": (str, False, None),
        "derivative": (str, False, "measurement"),
        "anti_windup": (str, False, "clamp"),
        "tau_f": (_NUM, False, 0.0),
    },
    "grid": {
        "kp": (list, True, None),
        "ki": (list, True, None),
        "kd": (list, True, None),
        "points": (int, False, 5),
        "kd_zero": (bool, False, True),
        "refine": (bool, False, True),
    },
    "quick": {
        "duration": (_NUM, False, None),
        "grid_points": (int, False, 2),
    },
    "plot": {
        "zoom": (list, False, None),
        "steady_after": (_NUM, False, 0.5),
    },
}


def _fail(source: str, key: str, msg: str):
    raise ValueError(f"{source}: {key}: {msg}")


def _validate(tree: dict, schema: dict, source: str, prefix: str = "") -> dict:
    """Checks keys and types against `schema`; returns the values with defaults."""
    for key in tree:
        if key not in schema:
            _fail(source, prefix + key, f"unknown key; allowed: {sorted(schema)}")
    out = {}
    for key, rule in schema.items():
        where = prefix + key
        if isinstance(rule, dict):
            sub = tree.get(key, {})
            if not isinstance(sub, dict):
                _fail(source, where, f"expected a table, got {sub!r}")
            out[key] = _validate(sub, rule, source, where + ".")
            continue
        types, required, default = rule
        if key not in tree:
            if required:
                _fail(source, where, "missing")
            out[key] = default
            continue
        value = tree[key]
        allowed = types if isinstance(types, tuple) else (types,)
        if isinstance(value, bool) and bool not in allowed:
            _fail(source, where, f"got {value!r}; expected {_type_names(allowed)}")
        if not isinstance(value, allowed):
            _fail(source, where, f"got {value!r}; expected {_type_names(allowed)}")
        out[key] = value
    return out


def _type_names(types) -> str:
    return " or ".join(t.__name__ for t in types)


def _range(source: str, key: str, value, lo: float, hi: float = np.inf, lo_open: bool = False):
    v = float(value)
    if not np.isfinite(v) or v < lo or v > hi or (lo_open and v == lo):
        bracket = "(" if lo_open else "["
        _fail(source, key, f"got {value!r}; expected a number in {bracket}{lo:g}, {hi:g}]")
    return v


def _bounds(source: str, key: str, value, positive: bool = True) -> tuple[float, float]:
    if (len(value) != 2 or any(isinstance(v, bool) or not isinstance(v, _NUM) for v in value)):
        _fail(source, key, f"got {value!r}; expected [lo, hi] (two numbers)")
    lo, hi = float(value[0]), float(value[1])
    if not (np.isfinite(lo) and np.isfinite(hi)) or (positive and lo <= 0) or hi < lo:
        _fail(source, key, f"got {value!r}; expected 0 < lo <= hi" if positive
              else f"got {value!r}; expected lo <= hi")
    return lo, hi


def _one_of(source: str, key: str, value, allowed) -> str:
    if value not in allowed:
        _fail(source, key, f"got {value!r}; expected one of {tuple(allowed)}")
    return value


def parse_spec(tree: dict, source: str = "<spec>", base_dir: Path | None = None) -> ExperimentSpec:
    """Validates a parsed experiment spec; see `load_spec`."""
    v = _validate(tree, _SCHEMA, source)
    plant = _one_of(source, "plant", v["plant"], ro.PLANTS)
    task = _one_of(source, "task", v["task"], control.TASKS)
    ctrls = v["controllers"]
    for c in ctrls:
        _one_of(source, "controllers", c, ro.CONTROLLERS)
    if sorted(ctrls) != ["mpc", "pid"]:
        _fail(source, "controllers", f"got {ctrls!r}; expected both 'mpc' and 'pid' once each "
              "(every figure compares the two)")
    duration = _range(source, "duration", v["duration"], 0.0, 1e4, lo_open=True)
    Ts = _range(source, "Ts", v["Ts"], 0.0, 1.0, lo_open=True)
    counts = int(_range(source, "counts_per_rev", v["counts_per_rev"], 1, 2.0**32))
    settle_band = (None if v["settle_band"] is None else
                   _range(source, "settle_band", v["settle_band"], 0.0, 1e4, lo_open=True))
    m = v["mpc"]
    Hp = _range(source, "mpc.Hp", m["Hp"], 1.0, float(ro.LoopConfig().hp_max))
    _one_of(source, "mpc.disturbance", m["disturbance"], control.DISTURBANCE_MODES)
    _one_of(source, "mpc.predictor", m["predictor"], ("published", "eq20"))
    _one_of(source, "mpc.reference", m["reference"], control.REFERENCE_MODES)
    p = v["pid"]
    _one_of(source, "pid.derivative", p["derivative"], pid.DERIVATIVE_MODES)
    _one_of(source, "pid.anti_windup", p["anti_windup"], pid.ANTI_WINDUP_MODES)
    tau_f = _range(source, "pid.tau_f", p["tau_f"], 0.0, 10.0)
    gains_file = None
    if p["gains_file"] is not None:
        gains_file = Path(p["gains_file"])
        if not gains_file.is_absolute() and base_dir is not None:
            gains_file = base_dir / gains_file
    g = v["grid"]
    grid = GridSpec(
        _bounds(source, "grid.kp", g["kp"]), _bounds(source, "grid.ki", g["ki"]),
        _bounds(source, "grid.kd", g["kd"]),
        int(_range(source, "grid.points", g["points"], 1, 50)), g["kd_zero"], g["refine"])
    q = v["quick"]
    quick_duration = min(duration, _range(source, "quick.duration", q["duration"], 0.0, 1e4,
                                          lo_open=True)) if q["duration"] is not None else duration
    quick_points = int(_range(source, "quick.grid_points", q["grid_points"], 1, 50))
    pl = v["plot"]
    zoom = None if pl["zoom"] is None else _bounds(source, "plot.zoom", pl["zoom"], positive=False)
    steady_after = _range(source, "plot.steady_after", pl["steady_after"], 0.0, 1e4)
    return ExperimentSpec(
        v["name"], v["figure"], v["description"], plant, task, tuple(ctrls), duration, Ts,
        counts, v["quantize"], v["seed"], settle_band, Hp, m["disturbance"], m["predictor"],
        m["reference"], gains_file, p["derivative"], p["anti_windup"], tau_f, grid, quick_duration,
        quick_points, zoom, steady_after, source)


def load_spec(path: str | Path) -> ExperimentSpec:
    """Reads and validates one experiment spec (nothing is compiled).

    Raises:
      ValueError: naming the key, for an unknown key, a missing or mistyped
        value, or a value out of range.
    """
    path = Path(path)
    try:
        tree = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{path.name}: not valid TOML: {e}") from None
    return parse_spec(tree, path.name, base_dir=path.parent)


def load_specs(specs_dir: str | Path = DEFAULT_SPECS_DIR) -> list[ExperimentSpec]:
    """The three paper specs from `specs_dir`, all validated before any runs."""
    specs_dir = Path(specs_dir)
    missing = [f for f in SPEC_FILES if not (specs_dir / f).exists()]
    if missing:
        raise FileNotFoundError(f"{specs_dir}: missing experiment spec(s) {missing}")
    return [load_spec(specs_dir / f) for f in SPEC_FILES]


# ------------------------------------------------------------------ gains


def load_gains_file(path: str | Path, n: int) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """Tuned PID gains from a TOML file's `[pid]` table (tolerant reader).

    kp, ki, kd are required; tau_f and kb default to 0. Each is a number or a
    list of n numbers, finite and >= 0. Optional strings `derivative` and
    `anti_windup` set the PID's modes. Other keys and tables are ignored.

    Returns:
      ({kp, ki, kd, tau_f, kb}: (n,) float64 arrays, {mode: value}).
    """
    path = Path(path)
    try:
        tree = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{path.name}: not valid TOML: {e}") from None
    table = tree.get("pid")
    if not isinstance(table, dict):
        raise ValueError(f"{path.name}: pid: missing table [pid] with kp, ki, kd")
    gains = {}
    for key in ("kp", "ki", "kd", "tau_f", "kb"):
        value = table.get(key, 0.0 if key in ("tau_f", "kb") else None)
        if value is None:
            raise ValueError(f"{path.name}: pid.{key}: missing")
        try:
            arr = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            arr = np.full(2, np.nan)
        if arr.shape not in ((), (n,)) or not np.all(np.isfinite(arr)) or np.any(arr < 0):
            raise ValueError(f"{path.name}: pid.{key}: got {value!r}; expected a number or "
                             f"{n} numbers, finite, >= 0")
        gains[key] = np.broadcast_to(arr, (n,)).astype(np.float64)
    modes = {}
    for key, allowed in (("derivative", pid.DERIVATIVE_MODES),
                         ("anti_windup", pid.ANTI_WINDUP_MODES)):
        if key in table:
            if table[key] not in allowed:
                raise ValueError(f"{path.name}: pid.{key}: got {table[key]!r}; expected one of "
                                 f"{allowed}")
            modes[key] = table[key]
    return gains, modes


def grid_axes(grid: GridSpec, points: int, center: tuple[float, float, float] | None = None
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The (kp, ki, kd) values of one grid stage.

    Coarse stage (center None): `points` log-spaced values over each [lo, hi]
    (kd prefixed by 0 when grid.kd_zero). Refinement: `points` log-spaced
    values spanning one coarse step either side of `center`; a kd centre of 0
    keeps the coarse kd values. Every stage has the same shape, so one
    compiled function serves both.
    """
    def coarse(b):
        return np.geomspace(b[0], b[1], points)

    def step(b):
        return (b[1] / b[0]) ** (1.0 / max(points - 1, 1))

    axes = []
    for i, b in enumerate((grid.kp, grid.ki, grid.kd)):
        if center is None or center[i] == 0.0 or b[1] == b[0]:
            vals = coarse(b)
        else:
            s = step(b)
            vals = np.geomspace(center[i] / s, center[i] * s, points)
        if i == 2 and grid.kd_zero:
            vals = np.concatenate([[0.0], vals])
        axes.append(vals)
    return tuple(axes)


# ------------------------------------------------------------------ running


def _compile(fn, *args, fast: bool):
    lowered = jax.jit(fn).lower(*args)
    if fast and jax.default_backend() == "cpu":
        try:
            return lowered.compile(_FAST_COMPILE)
        except Exception:  # noqa: BLE001 - an XLA without these options: default build
            pass
    return lowered.compile()


def _np(tree):
    return jax.tree_util.tree_map(np.asarray, tree)


def loop_config(spec: ExperimentSpec, controller: str, duration: float, **modes) -> ro.LoopConfig:
    """The rollout configuration of `spec` for one controller (traces on)."""
    return ro.LoopConfig(
        plant=spec.plant, task=spec.task, controller=controller, duration=duration, Ts=spec.Ts,
        disturbance=spec.disturbance, reference=spec.reference, predictor=spec.predictor,
        derivative=modes.get("derivative", spec.derivative),
        anti_windup=modes.get("anti_windup", spec.anti_windup),
        quantize=spec.quantize, settle_band=spec.settle_band, traces=True)


def scenario(spec: ExperimentSpec, cfg: ro.LoopConfig) -> ro.Scenario:
    """The default plant, model and reference, with the spec's H_p and encoder."""
    return ro.default_scenario(cfg, Hp=spec.Hp, counts_per_rev=spec.counts_per_rev,
                               seed=spec.seed)


def _gains_batch(kp, ki, kd, tau_f, kb, n, dtype) -> pid.PIDGains:
    col = lambda x: jnp.asarray(np.repeat(np.asarray(x, np.float64)[:, None], n, 1), dtype)  # noqa: E731
    return pid.PIDGains(col(kp), col(ki), col(kd), col(tau_f), col(kb))


def _take(tree, i):
    return jax.tree_util.tree_map(lambda x: x[i], tree)


def grid_search(spec: ExperimentSpec, cfg: ro.LoopConfig, base: ro.Scenario, points: int,
                refine: bool, fast: bool, log=print) -> tuple[dict, ro.Metrics, str]:
    """Grid search of shared (kp, ki, kd) on the paper's criterion `Metrics.sse`.

    Returns:
      ({kp, ki, kd, tau_f, kb}: (n,) arrays, the best run's Metrics (numpy,
      with traces), a description of the search).
    """
    n = cfg.n_joints
    dtype = base.model.mass.dtype
    axes_in = ro.Scenario(None, None, None, None, 0, None, None)
    batched = jax.vmap(partial(ro.rollout, cfg), in_axes=(axes_in,))
    compiled = None
    best = None  # (sse, gains tuple, metrics)
    evaluated = diverged = slack_count = 0
    stages = [None] + ([True] if refine and points > 1 else [])
    for stage in stages:
        center = None if stage is None else best[1][:3]
        kp, ki, kd = grid_axes(spec.grid, points, center)
        G = np.array(list(itertools.product(kp, ki, kd)))
        gains = _gains_batch(G[:, 0], G[:, 1], G[:, 2], np.full(len(G), spec.tau_f),
                             np.zeros(len(G)), n, dtype)
        sc = base._replace(pid=gains)
        if compiled is None:
            compiled = _compile(batched, sc, fast=fast)
        t0 = time.perf_counter()
        m = _np(compiled(sc))
        slack = m.min_tension < 0  # needs a pushing cable: the rigid-cable plant is invalid
        sse = np.where(m.diverged | slack | ~np.isfinite(m.sse), np.inf, m.sse)
        evaluated += len(G)
        diverged += int(m.diverged.sum())
        slack_count += int((slack & ~m.diverged).sum())
        i = int(np.argmin(sse))
        log(f"   grid stage {'refine' if stage else 'coarse'}: {len(G)} variants in "
            f"{time.perf_counter() - t0:.1f} s, {int(m.diverged.sum())} diverged, "
            f"{int((slack & ~m.diverged).sum())} slack, best sse "
            f"{sse[i]:.4g} at kp={G[i, 0]:.4g} ki={G[i, 1]:.4g} kd={G[i, 2]:.4g}")
        if np.isfinite(sse[i]) and (best is None or sse[i] < best[0]):
            best = (float(sse[i]), tuple(G[i]) + (spec.tau_f,), _take(m, i))
    if best is None:
        raise RuntimeError(f"{spec.name}: every PID grid variant diverged or went slack; "
                           "change [grid]")
    kp, ki, kd, tau_f = best[1]
    full = lambda v: np.full(n, float(v))  # noqa: E731
    gains = dict(kp=full(kp), ki=full(ki), kd=full(kd), tau_f=full(tau_f), kb=full(0.0))
    desc = (f"grid search, {len(stages)} stage(s) x {len(G)} variants ({diverged} diverged, "
            f"{slack_count} slack of {evaluated}), shared gains, best sse {best[0]:.4g}")
    return gains, best[2], desc


def run_experiment(spec: ExperimentSpec, *, quick: bool = False, gains: str = "auto",
                   log=print) -> dict:
    """Runs one experiment under MPC and PID.

    Args:
      spec: the experiment.
      quick: the short smoke version (quick duration and grid, fast compile).
      gains: "auto" (the tuned file when it exists, else the grid search) or
        "grid" (always the grid search).
    Returns:
      {"spec", "duration", "mpc": Metrics, "pid": Metrics (numpy, with
      traces), "gains": {kp, ki, kd, tau_f, kb}, "gains_source": str,
      "pid_modes": {derivative, anti_windup}, "reference": the scenario's
      reference pytree}.
    """
    duration = spec.quick_duration if quick else spec.duration
    points = spec.quick_grid_points if quick else spec.grid.points
    refine = spec.grid.refine and not quick
    out: dict[str, Any] = {"spec": spec, "duration": duration}

    t0 = time.perf_counter()
    cfg = loop_config(spec, "mpc", duration)
    sc = scenario(spec, cfg)
    run = _compile(partial(ro.rollout, cfg), sc, fast=quick)
    out["mpc"] = _np(run(sc))
    out["reference"] = _np(sc.reference)
    log(f"   mpc (H_p = {spec.Hp:g}) done in {time.perf_counter() - t0:.1f} s")

    t0 = time.perf_counter()
    use_file = gains == "auto" and spec.gains_file is not None and spec.gains_file.exists()
    if use_file:
        g, modes = load_gains_file(spec.gains_file, spec.n_joints)
        cfg = loop_config(spec, "pid", duration, **modes)
        sc = scenario(spec, cfg)
        dtype = sc.model.mass.dtype
        sc = sc._replace(pid=pid.PIDGains(*(jnp.asarray(g[k], dtype)
                                            for k in ("kp", "ki", "kd", "tau_f", "kb"))))
        run = _compile(partial(ro.rollout, cfg), sc, fast=quick)
        out["pid"] = _np(run(sc))
        out["gains_source"] = f"file {spec.gains_file.name}"
    else:
        modes = {}
        cfg = loop_config(spec, "pid", duration)
        sc = scenario(spec, cfg)
        g, m, desc = grid_search(spec, cfg, sc, points, refine, fast=quick, log=log)
        out["pid"] = m
        out["gains_source"] = desc
    out["gains"] = g
    out["settle_band"] = cfg.band
    out["pid_modes"] = {"derivative": cfg.derivative, "anti_windup": cfg.anti_windup}
    log(f"   pid ({out['gains_source']}) done in {time.perf_counter() - t0:.1f} s")
    return out


# ------------------------------------------------------------------ analysis


def _finite_or_none(x):
    x = float(x)
    return x if np.isfinite(x) else None


def summarize(m: ro.Metrics) -> dict:
    """Table row of one run: worst joint for the errors and the overshoot,
    mean over joints for the RMS current and RMS du."""
    return {
        "rms_error": float(np.max(m.rms_error)),
        "max_error": float(np.max(m.max_error)),
        "overshoot": float(np.max(m.overshoot)),
        "settling_time": float(m.settling_time),
        "rms_current": float(np.mean(m.rms_current)),
        "rms_du": float(np.mean(m.rms_du)),
        "min_tension": _finite_or_none(m.min_tension),  # None for the pendulum (no cables)
        "diverged": bool(m.diverged),
        "sse": float(m.sse),
    }


def gravity_error_fit(traces: ro.Traces, velocity_steps, step_duration: float,
                      steady_after: float) -> dict:
    """The pendulum's gravity-driven error: a least-squares fit of the speed
    error over the steady part of every step (t - t_step >= steady_after),
        e(t) = a sin(theta) + b cos(theta) + c_j   (c_j: one offset per step),
    returning the amplitude hypot(a, b) [rad/s], the steady RMS error and the
    residual RMS after the fit. NaN when fewer than 20 steady samples exist.
    """
    t = np.asarray(traces.t, np.float64)
    err = np.asarray(traces.y[:, 0] - traces.ref[:, 0], np.float64)
    theta = np.asarray(traces.q_meas[:, 0], np.float64)
    n_steps = len(np.atleast_1d(velocity_steps))
    idx = np.clip(np.floor(t / step_duration + 1e-9).astype(int), 0, n_steps - 1)
    since = t - idx * step_duration
    mask = since >= steady_after - 1e-9
    nan = {"amplitude": float("nan"), "steady_rms": float("nan"), "residual_rms": float("nan"),
           "samples": int(mask.sum())}
    if mask.sum() < 20:
        return nan
    steps = np.unique(idx[mask])
    X = np.column_stack([np.sin(theta[mask]), np.cos(theta[mask])]
                        + [(idx[mask] == j).astype(float) for j in steps])
    coef, *_ = np.linalg.lstsq(X, err[mask], rcond=None)
    resid = err[mask] - X @ coef
    return {"amplitude": float(np.hypot(coef[0], coef[1])),
            "steady_rms": float(np.sqrt(np.mean(err[mask] ** 2))),
            "residual_rms": float(np.sqrt(np.mean(resid**2))), "samples": int(mask.sum())}


def peak_beyond_final(traces: ro.Traces, Ts: float, t_end: float) -> tuple[float, float]:
    """(largest excursion of any joint past its final reference, in the
    direction of the move, at any time [rad]; when [s]) -- unlike
    `Metrics.overshoot`, which counts only after the reference stops."""
    y, ref = np.asarray(traces.y), np.asarray(traces.ref)
    k_end = min(int(round(t_end / Ts)), len(y) - 1)
    final = ref[k_end]
    beyond = (y - final) * np.sign(final - ref[0])
    k, j = np.unravel_index(np.argmax(beyond), beyond.shape)
    return max(float(beyond[k, j]), 0.0), float(np.asarray(traces.t)[k])


def findings(results: list[dict]) -> list[dict]:
    """The paper's three qualitative claims, judged on this run.

    Rules (stated before the run, not tuned to it):
      (1) gravity error: on the pendulum, the PID's fitted sinusoidal error
          amplitude (`gravity_error_fit`) is at least 2x the MPC's and at
          least 2 velocity quanta (2 pi / counts / T_s).
      (2) smoothness: in each experiment, the MPC's RMS du (mean over joints)
          is below the PID's.
      (3) end-of-move overshoot, robot position task: the PID's worst-joint
          overshoot exceeds 2 encoder counts and the MPC's does not ("holds");
          both exceed it but the PID's is at least 3x the MPC's ("partly");
          otherwise "does not hold". N/A when the run ends before the move.
    """
    out = []

    pend = next((r for r in results if r["spec"].plant == "pendulum"), None)
    if pend is not None:
        s = pend["spec"]
        ref = pend["reference"]
        fits = {c: gravity_error_fit(pend[c].traces, ref.velocity_steps,
                                     float(ref.step_duration), s.steady_after)
                for c in ("mpc", "pid")}
        quantum = 2 * np.pi / s.counts_per_rev / s.Ts
        a_m, a_p = fits["mpc"]["amplitude"], fits["pid"]["amplitude"]
        if not (np.isfinite(a_m) and np.isfinite(a_p)):
            verdict = "n/a (run too short for a steady window)"
        elif a_p >= 2 * a_m and a_p >= 2 * quantum:
            verdict = "holds"
        elif a_p >= 2 * a_m:
            verdict = (f"does not hold (MPC's is {a_p / max(a_m, 1e-30):.3g}x smaller, but the "
                       "PID's is below 2 velocity quanta: no visible sinusoid to remove)")
        else:
            verdict = "does not hold (the MPC's sinusoid is not 2x smaller than the PID's)"
        out.append({
            "finding": "(1) MPC removes the pendulum's gravity-driven sinusoidal error that PID "
                       "leaves",
            "verdict": verdict,
            "numbers": {"amplitude_mpc": a_m, "amplitude_pid": a_p, "velocity_quantum": quantum,
                        "steady_rms_mpc": fits["mpc"]["steady_rms"],
                        "steady_rms_pid": fits["pid"]["steady_rms"],
                        "residual_rms_mpc": fits["mpc"]["residual_rms"],
                        "residual_rms_pid": fits["pid"]["residual_rms"]},
            "text": f"fitted sin(theta) error amplitude: PID {a_p:.4g} rad/s, MPC {a_m:.4g} rad/s "
                    f"(velocity quantum {quantum:.3g} rad/s); steady RMS error PID "
                    f"{fits['pid']['steady_rms']:.4g}, MPC {fits['mpc']['steady_rms']:.4g} rad/s",
        })

    per = {}
    for r in results:
        du_m, du_p = float(np.mean(r["mpc"].rms_du)), float(np.mean(r["pid"].rms_du))
        per[r["spec"].name] = {"rms_du_mpc": du_m, "rms_du_pid": du_p,
                               "pid_over_mpc": du_p / du_m if du_m > 0 else float("inf")}
    holds = [v["rms_du_mpc"] < v["rms_du_pid"] for v in per.values()]
    verdict = ("holds" if all(holds) else "does not hold" if not any(holds) else
               "partly (holds in " + ", ".join(k for k, v in per.items()
                                              if v["rms_du_mpc"] < v["rms_du_pid"]) + " only)")
    out.append({
        "finding": "(2) MPC's control signal is smoother than PID's with quantised encoders",
        "verdict": verdict, "numbers": per,
        "text": "; ".join(f"{k}: RMS du PID {v['rms_du_pid']:.4g} A, MPC {v['rms_du_mpc']:.4g} A"
                          for k, v in per.items()),
    })

    pos = next((r for r in results if r["spec"].plant == "cable_robot"
                and r["spec"].task == "position"), None)
    if pos is not None:
        s = pos["spec"]
        o_m, o_p = float(np.max(pos["mpc"].overshoot)), float(np.max(pos["pid"].overshoot))
        thr = 2 * 2 * np.pi / s.counts_per_rev
        t_end = float(pos["reference"].duration)
        if pos["duration"] <= t_end:
            verdict = "n/a (run ends before the move does)"
        elif o_p > thr and o_m <= thr:
            verdict = "holds"
        elif o_p > thr and o_p >= 3 * o_m:
            verdict = "partly (both overshoot; PID by far more)"
        elif o_p <= thr:
            verdict = "does not hold (the PID does not overshoot by more than 2 counts)"
        else:
            verdict = ("does not hold (both overshoot, " + ("the MPC more" if o_m > o_p else
                       "the PID less than 3x the MPC") + ")")
        vel = next((r for r in results if r["spec"].plant == "cable_robot"
                    and r["spec"].task == "velocity"), None)
        extra = ""
        beyond = {c: peak_beyond_final(pos[c].traces, s.Ts, t_end) for c in ("mpc", "pid")}
        numbers = {"overshoot_mpc": o_m, "overshoot_pid": o_p, "threshold": thr,
                   "peak_beyond_final_mpc": beyond["mpc"][0], "time_peak_mpc": beyond["mpc"][1],
                   "peak_beyond_final_pid": beyond["pid"][0], "time_peak_pid": beyond["pid"][1],
                   "settling_mpc": float(pos["mpc"].settling_time),
                   "settling_pid": float(pos["pid"].settling_time)}
        if vel is not None:
            numbers["velocity_overshoot_mpc"] = float(np.max(vel["mpc"].overshoot))
            numbers["velocity_overshoot_pid"] = float(np.max(vel["pid"].overshoot))
            extra = (f"; velocity task (rad/s): PID {numbers['velocity_overshoot_pid']:.4g}, "
                     f"MPC {numbers['velocity_overshoot_mpc']:.4g}")
        out.append({
            "finding": "(3) PID overshoots at the end of the move and MPC does not",
            "verdict": verdict, "numbers": numbers,
            "text": f"position task, worst-joint overshoot: PID {o_p:.4g} rad, MPC {o_m:.4g} rad "
                    f"(2 counts = {thr:.3g} rad); peak beyond the final reference at any time: PID "
                    f"{beyond['pid'][0]:.4g} rad at {beyond['pid'][1]:.3g} s, MPC "
                    f"{beyond['mpc'][0]:.4g} rad at {beyond['mpc'][1]:.3g} s; settling (band "
                    f"{pos['settle_band']:g} rad) PID {numbers['settling_pid']:.3g} s, "
                    f"MPC {numbers['settling_mpc']:.3g} s" + extra,
        })
    return out


# ------------------------------------------------------------------ Table I


def _cast(tree, dtype):
    return jax.tree_util.tree_map(
        lambda x: jnp.asarray(x, dtype) if jnp.issubdtype(jnp.asarray(x).dtype, jnp.floating)
        else x, tree)


def _time_us(fn, args, calls: int, warmup: int) -> tuple[float, float]:
    """(median, mean) wall time [us] of fn(*args) with block_until_ready."""
    for _ in range(warmup):
        jax.block_until_ready(fn(*args))
    ts = np.empty(calls)
    for i in range(calls):
        t0 = time.perf_counter_ns()
        jax.block_until_ready(fn(*args))
        ts[i] = time.perf_counter_ns() - t0
    return float(np.median(ts) / 1e3), float(np.mean(ts) / 1e3)


def control_step_functions(gains_pos: dict | None = None, Hp_vel: float = 11.0,
                           Hp_pos: float = 14.0, dtype=jnp.float32, fk_iterations: int = 3):
    """Single-robot, single-step control functions and their arguments.

    Returns {name: (fn, args)} for "pid", "pd", "velocity_mpc" and
    "position_mpc". Each fn is jitted and takes only what changes every step:
    the controller state, the measured joints (q, qd) (6,), the reference
    sample(s) and, for the MPC, the last pose estimate. The robot model, the
    gains and H_p are constants of the compiled step, as on a deployed
    controller. The MPC steps run forward kinematics (`fk_iterations` Newton
    iterations warm-started from the last pose), the model terms (M, h_N) and
    the law with its disturbance update; the PID and PD steps run
    `pid.update` (PD: Ki = 0). The state is a mid-move sample of the paper's
    trajectory, 1 mrad off the reference.
    """
    p = _cast(cable_robot.default_params(), dtype)
    traj = _cast(cable_robot.default_trajectory(), dtype)
    Ts = 2e-3
    n = cable_robot.N_CABLES
    ref = references.robot_joint_reference(p, traj, 252, Ts)
    k = 250
    quat = jnp.array([1.0, 0.0, 0.0, 0.0], dtype)
    q = ref.pos[k] + jnp.asarray(1e-3, dtype)
    qd = ref.vel[k]
    pose = (jnp.asarray(traj.start + 0.5 * (traj.end - traj.start), dtype), quat)
    # r(t_k) and r(t_{k+1}): all the closed-form laws and the PID read.
    target = control.Target(ref.pos[k], ref.vel[k], ref.pos[k + 1:k + 2], ref.vel[k + 1:k + 2])
    zeros_terms = (jnp.zeros((n, n), dtype), jnp.zeros(n, dtype))
    u_hold = jnp.zeros(n, dtype)
    K_tau = p.torque_constant * jnp.ones(n, dtype)
    g = gains_pos or {"kp": 100.0, "ki": 1000.0, "kd": 0.5, "tau_f": 0.0, "kb": 0.0}
    full = lambda v: jnp.asarray(np.broadcast_to(np.asarray(v, np.float64), (n,)), dtype)  # noqa: E731
    out = {}
    for name, ki_zero in (("pid", False), ("pd", True)):
        gains = pid.PIDGains(full(g["kp"]), full(0.0 if ki_zero else g["ki"]), full(g["kd"]),
                             full(g.get("tau_f", 0.0)), full(g.get("kb", 0.0)))
        c = control.pid_controller("position", gains, p.current_limit, Ts)

        def pid_step(state, q_m, qd_m, target, c=c):
            return c.update(state, control.Observation(q_m, qd_m, *zeros_terms), target)

        state = c.init(control.Observation(q, qd, *zeros_terms), u_hold)
        out[name] = (pid_step, (state, q, qd, target))

    for name, task, Hp in (("velocity_mpc", "velocity", Hp_vel),
                           ("position_mpc", "position", Hp_pos)):
        c = control.mpc_controller(task, control.MPCParams(jnp.asarray(Hp, dtype)), K_tau,
                                   p.current_limit, Ts)

        def mpc_step(state, pose, q_m, qd_m, target, c=c):
            position, quat_est, _ = cable_robot.forward_kinematics(
                p, q_m, pose[0], pose[1], iterations=fk_iterations)
            M, h = cable_robot.terms(p, position, quat_est, qd_m)
            u, state = c.update(state, control.Observation(q_m, qd_m, M, h), target)
            return u, state, (position, quat_est)

        state = c.init(control.Observation(q, qd, *zeros_terms), u_hold)
        out[name] = (mpc_step, (state, pose, q, qd, target))
    return out


def time_control_steps(calls: int = 3000, warmup: int = 200, gains_pos: dict | None = None,
                       Hp_vel: float = 11.0, Hp_pos: float = 14.0, fast: bool = False) -> list[dict]:
    """Table I on this machine: per-step latency of each controller [us]
    (median and mean over `calls` jitted calls after `warmup` calls)."""
    fns = control_step_functions(gains_pos, Hp_vel, Hp_pos)
    labels = {"pid": "PID", "pd": "PD (PID with Ki = 0)",
              "velocity_mpc": "velocity MPC (FK + model + law 19)",
              "position_mpc": "position MPC (FK + model + law 30)"}
    rows = []
    for name, (fn, args) in fns.items():
        # The full run times jax.jit's C++ dispatch path (the fastest from Python).
        compiled = _compile(fn, *args, fast=True) if fast else jax.jit(fn)
        med, mean = _time_us(compiled, args, calls, warmup)
        rows.append({"controller": labels[name], "key": name, "median_us": med, "mean_us": mean,
                     "paper_us": PAPER_TIMING_US[name]})
    x = jnp.zeros(6, jnp.float32)
    trivial = _compile(lambda x: x + 1, x, fast=True) if fast else jax.jit(lambda x: x + 1)
    med, mean = _time_us(trivial, (x,), calls, warmup)
    rows.append({"controller": "trivial jitted call (dispatch floor)", "key": "floor",
                 "median_us": med, "mean_us": mean, "paper_us": None})
    return rows


# ------------------------------------------------------------------ figures


def _figure(*args, **kwargs):
    from matplotlib.figure import Figure

    return Figure(*args, **kwargs)


def _t_end(r) -> float:
    ref = r["reference"]
    if r["spec"].plant == "pendulum":
        return float((np.size(ref.velocity_steps) - 1) * ref.step_duration)
    return float(ref.duration)


def plot_pendulum(r: dict, path: Path, fits: dict | None = None) -> None:
    """Fig. 2: speed and reference vs time, and the speed error, MPC vs PID."""
    fig = _figure(figsize=(9, 6))
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    tr_m, tr_p = r["mpc"].traces, r["pid"].traces
    ax1.plot(tr_p.t, tr_p.ref[:, 0], "k--", lw=1.2, label="reference")
    ax1.plot(tr_p.t, tr_p.y[:, 0], color="tab:red", lw=0.9, label="PID")
    ax1.plot(tr_m.t, tr_m.y[:, 0], color="tab:blue", lw=0.9, label=f"MPC (H_p = {r['spec'].Hp:g})")
    ax1.set_ylabel("speed [rad/s]")
    ax1.legend(loc="best", fontsize=8)
    ax1.set_title("Fig. 2 (simulated): direct-drive pendulum, velocity steps")
    ax2.plot(tr_p.t, tr_p.y[:, 0] - tr_p.ref[:, 0], color="tab:red", lw=0.8, label="PID")
    ax2.plot(tr_m.t, tr_m.y[:, 0] - tr_m.ref[:, 0], color="tab:blue", lw=0.8, label="MPC")
    ax2.set_ylim(-1.0, 1.0)
    ax2.set_ylabel("speed error [rad/s]\n(clipped to +-1)")
    ax2.set_xlabel("time [s]")
    if fits:
        ax2.set_title(f"fitted sin(theta) error amplitude: PID {fits['pid']:.3g} rad/s, "
                      f"MPC {fits['mpc']:.3g} rad/s", fontsize=9)
    ax2.legend(loc="best", fontsize=8)
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def plot_robot(r: dict, path: Path, title: str, unit: str) -> None:
    """Figs. 4 and 5: the six joints' error (top) and currents (bottom),
    PID (left) and MPC (right), on shared axes."""
    fig = _figure(figsize=(11, 7))
    axs = fig.subplots(2, 2, sharex=True)
    for col, c in enumerate(("pid", "mpc")):
        tr = r[c].traces
        label = "PID" if c == "pid" else f"MPC (H_p = {r['spec'].Hp:g})"
        err = tr.y - tr.ref
        for j in range(err.shape[1]):
            axs[0, col].plot(tr.t, err[:, j], lw=0.8, label=f"motor {j + 1}")
            axs[1, col].plot(tr.t, tr.u[:, j], lw=0.6)
        axs[0, col].set_title(f"{label}: error", fontsize=10)
        axs[1, col].set_title(f"{label}: control input", fontsize=10)
        axs[1, col].set_xlabel("time [s]")
        for ax in axs[:, col]:
            ax.axvline(_t_end(r), color="k", lw=0.6, ls=":")
            ax.grid(alpha=0.3)
    for row in range(2):
        lo = min(axs[row, 0].get_ylim()[0], axs[row, 1].get_ylim()[0])
        hi = max(axs[row, 0].get_ylim()[1], axs[row, 1].get_ylim()[1])
        for col in range(2):
            axs[row, col].set_ylim(lo, hi)
    axs[0, 0].set_ylabel(f"error [{unit}]")
    axs[1, 0].set_ylabel("current [A]")
    axs[0, 1].legend(loc="best", fontsize=7, ncol=2)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def plot_overshoot(r: dict, path: Path) -> None:
    """Fig. 6: one motor's position (the PID's worst overshoot) over the whole
    move (left), and its deviation from the final reference around the end of
    the move (right, zoomed to the overshoot's scale), PID vs MPC."""
    tr_p, tr_m = r["pid"].traces, r["mpc"].traces
    j = int(np.argmax(r["pid"].overshoot))
    t = np.asarray(tr_p.t)
    t_end = _t_end(r)
    zoom = r["spec"].zoom or (t_end - 0.15, t_end + 0.5)
    sel = (t >= zoom[0]) & (t <= zoom[1])
    if sel.sum() < 2:  # run shorter than the zoom window (quick mode)
        sel = np.ones_like(t, bool)
    k_end = min(int(round(t_end / r["spec"].Ts)), len(t) - 1)
    final = float(tr_p.ref[k_end, j])
    count = 2 * np.pi / r["spec"].counts_per_rev
    fig = _figure(figsize=(11, 4.5))
    ax1, ax2 = fig.subplots(1, 2)
    ax1.plot(t, tr_p.ref[:, j], "k--", lw=1.2, label="reference")
    ax1.plot(t, tr_p.y[:, j], color="tab:red", lw=1.0, label="PID")
    ax1.plot(t, tr_m.y[:, j], color="tab:blue", lw=1.0, label="MPC")
    ax1.set_ylabel(f"motor {j + 1} angle [rad]")
    ax1.set_title(f"motor {j + 1}: whole move", fontsize=10)
    ax1.legend(loc="best", fontsize=8)
    mrad = lambda x: 1e3 * (np.asarray(x) - final)  # noqa: E731
    ax2.plot(t[sel], mrad(tr_p.ref[sel, j]), "k--", lw=1.2, label="reference")
    ax2.plot(t[sel], mrad(tr_p.y[sel, j]), color="tab:red", lw=1.0, label="PID")
    ax2.plot(t[sel], mrad(tr_m.y[sel, j]), color="tab:blue", lw=1.0, label="MPC")
    for sgn in (-1, 1):
        ax2.axhline(sgn * 1e3 * count, color="0.5", lw=0.6, ls=":")
    scale = 1e3 * max(float(np.max(r["pid"].overshoot)), float(np.max(r["mpc"].overshoot)),
                      2 * count)
    ax2.set_ylim(-4 * scale, 4 * scale)
    ax2.set_ylabel(f"motor {j + 1} angle - final reference [mrad]")
    ax2.set_title(f"end of the move (dotted: +-1 encoder count)\novershoot after t = {t_end:g} s: "
                  f"PID {float(r['pid'].overshoot[j]):.3g} rad, MPC "
                  f"{float(r['mpc'].overshoot[j]):.3g} rad", fontsize=9)
    ax2.legend(loc="best", fontsize=8)
    for ax in (ax1, ax2):
        ax.axvline(t_end, color="k", lw=0.6, ls=":")
        ax.set_xlabel("time [s]")
        ax.grid(alpha=0.3)
    fig.suptitle("Fig. 6 (simulated): position control, one motor at the end of the move")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


# ------------------------------------------------------------------ table

_COLUMNS = (("rms_error", "rms err"), ("max_error", "max err"), ("overshoot", "overshoot"),
            ("settling_time", "settling [s]"), ("rms_current", "rms current [A]"),
            ("rms_du", "rms du [A]"), ("min_tension", "min tension [N]"),
            ("diverged", "diverged"))


def _fmt(v) -> str:
    if isinstance(v, bool):
        return "yes" if v else "no"
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "-"
    return f"{v:.4g}"


def _gains_text(g: dict) -> str:
    def one(x):
        x = np.asarray(x)
        return f"{x[0]:.4g}" if np.allclose(x, x[0]) else "[" + ", ".join(f"{v:.3g}" for v in x) + "]"

    return f"kp={one(g['kp'])} ki={one(g['ki'])} kd={one(g['kd'])} tau_f={one(g['tau_f'])}"


def experiment_rows(results: list[dict]) -> list[dict]:
    rows = []
    for r in results:
        s = r["spec"]
        unit = "rad/s" if s.task == "velocity" else "rad"
        for c in ("mpc", "pid"):
            row = {"experiment": s.name, "figure": s.figure, "plant": s.plant, "task": s.task,
                   "unit": unit, "controller": c, "duration_s": r["duration"],
                   "settle_band": r["settle_band"], "counts_per_rev": s.counts_per_rev,
                   "quantized": s.quantize,
                   **summarize(r[c])}
            if c == "mpc":
                row["settings"] = (f"H_p={s.Hp:g}, d={s.disturbance}, predictor={s.predictor}, "
                                   f"reference={s.reference}")
                row["gains_source"] = "-"
            else:
                row["settings"] = (_gains_text(r["gains"]) + f", derivative on "
                                   f"{r['pid_modes']['derivative']}, anti-windup "
                                   f"{r['pid_modes']['anti_windup']}")
                row["gains_source"] = r["gains_source"]
            rows.append(row)
    return rows


def format_table(rows: list[dict], timing: list[dict], found: list[dict], meta: dict) -> str:
    lines = ["# Seed paper experiments, simulated (jaxmpc reproduce)", ""]
    lines.append(f"- command: `{meta['command']}`")
    lines.append(f"- machine: {meta['machine']}; jax {meta['jax']} ({meta['backend']}), "
                 f"dtype {meta['dtype']}; date {meta['date']}; wall time {meta['wall_s']:.0f} s"
                 + (f"; load average at the end {meta['load_average'][0]:.1f}"
                    if meta.get("load_average") else ""))
    lines.append("- errors and overshoot: worst joint; rms current, rms du: mean over joints; "
                 "units rad (position) or rad/s (velocity)")
    lines.append("")
    head = ["experiment", "controller"] + [h for _, h in _COLUMNS] + ["gains source"]
    lines.append("| " + " | ".join(head) + " |")
    lines.append("|" + "---|" * len(head))
    for r in rows:
        cells = [f"{r['figure']} {r['experiment']} [{r['unit']}]", r["controller"].upper()]
        cells += [_fmt(r[k]) for k, _ in _COLUMNS] + [r["gains_source"]]
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    lines.append("Settings:")
    for r in rows:
        if r["controller"] == "mpc":
            lines.append(f"- {r['experiment']}: {r['duration_s']:g} s, encoder "
                         f"{r['counts_per_rev']} counts/rev "
                         f"({'quantised' if r['quantized'] else 'not quantised'}), settling band "
                         f"{r['settle_band']:g} {r['unit']}")
        lines.append(f"  - {r['controller'].upper()}: {r['settings']}")
    lines.append("")
    lines.append("## Table I: mean computation time of one control step (one robot, jitted, "
                 f"{meta['dtype']})")
    lines.append("")
    lines.append("| controller | this machine, median [us] | this machine, mean [us] | paper, "
                 "QNX [us] |")
    lines.append("|---|---|---|---|")
    for t in timing:
        lines.append(f"| {t['controller']} | {t['median_us']:.1f} | {t['mean_us']:.1f} | "
                     f"{_fmt(t['paper_us'])} |")
    lines.append("")
    lines.append("## Findings")
    lines.append("")
    for f in found:
        lines.append(f"- {f['finding']}: **{f['verdict']}**. {f['text']}.")
    return "\n".join(lines) + "\n"


def _json_safe(x):
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return _finite_or_none(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.ndarray):
        return _json_safe(x.tolist())
    if isinstance(x, Path):
        return str(x)
    return x


def _write_csv(path: Path, rows: list[dict]) -> None:
    keys = list(rows[0])
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if v is None else v) for k, v in r.items()})


def _machine() -> str:
    return f"{platform.machine()} {platform.system()}, {os.cpu_count()} CPU cores, " \
           f"python {platform.python_version()}"


# ------------------------------------------------------------------ driver


def reproduce(out: str | Path = "results/paper", *, quick: bool = False,
              specs_dir: str | Path = DEFAULT_SPECS_DIR, gains: str = "auto",
              timing_calls: int | None = None, command: str = "jaxmpc reproduce",
              log=print) -> dict:
    """Runs every paper experiment and writes the figures and tables to `out`.

    Args:
      out: output folder (created).
      quick: short smoke version (each spec's [quick] duration and grid, fast
        compile, few timing calls).
      specs_dir: folder holding the three experiment specs.
      gains: "auto" (tuned file if present, else grid search) or "grid".
      timing_calls: calls per Table I timing (default 3000, quick 100).
    Returns:
      {"rows", "timing", "findings", "files", "text"}.
    """
    if gains not in ("auto", "grid"):
        raise ValueError(f"gains: got {gains!r}; expected 'auto' or 'grid'")
    t_start = time.perf_counter()
    specs = load_specs(specs_dir)  # all validated before anything compiles
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    results = []
    for s in specs:
        log(f"== {s.figure} {s.name}: {s.plant} {s.task}, "
            f"{s.quick_duration if quick else s.duration:g} s")
        results.append(run_experiment(s, quick=quick, gains=gains, log=log))

    files = []
    pend = next(r for r in results if r["spec"].plant == "pendulum")
    vel = next(r for r in results if r["spec"].plant == "cable_robot" and r["spec"].task ==
               "velocity")
    pos = next(r for r in results if r["spec"].plant == "cable_robot" and r["spec"].task ==
               "position")
    found = findings(results)
    f1 = next((f for f in found if f["finding"].startswith("(1)")), None)
    fits = None
    if f1 is not None:
        fits = {"pid": f1["numbers"]["amplitude_pid"], "mpc": f1["numbers"]["amplitude_mpc"]}
    for name, fn in (("fig2_pendulum.png", lambda p: plot_pendulum(pend, p, fits)),
                     ("fig4_robot_velocity.png", lambda p: plot_robot(
                         vel, p, "Fig. 4 (simulated): cable robot, velocity control", "rad/s")),
                     ("fig5_robot_position.png", lambda p: plot_robot(
                         pos, p, "Fig. 5 (simulated): cable robot, position control", "rad")),
                     ("fig6_pid_overshoot.png", lambda p: plot_overshoot(pos, p))):
        fn(out / name)
        files.append(out / name)

    log("== Table I: control-step latency")
    calls = timing_calls if timing_calls is not None else (100 if quick else 3000)
    timing = time_control_steps(calls=calls, warmup=max(10, calls // 10), gains_pos=pos["gains"],
                                Hp_vel=vel["spec"].Hp, Hp_pos=pos["spec"].Hp, fast=quick)

    rows = experiment_rows(results)
    meta = {"command": command, "machine": _machine(), "jax": jax.__version__,
            "backend": jax.default_backend(),
            "dtype": str(jnp.result_type(float)),
            "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
            "wall_s": time.perf_counter() - t_start, "quick": quick,
            "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None}
    text = format_table(rows, timing, found, meta)
    (out / "table.md").write_text(text)
    _write_csv(out / "experiments.csv", rows)
    _write_csv(out / "timing.csv", timing)
    summary = {"meta": meta, "experiments": rows, "timing": timing, "findings": found,
               "gains": {r["spec"].name: r["gains"] for r in results},
               "specs": {r["spec"].name: dataclasses.asdict(r["spec"]) for r in results}}
    (out / "summary.json").write_text(json.dumps(_json_safe(summary), indent=2))
    files += [out / "table.md", out / "experiments.csv", out / "timing.csv", out / "summary.json"]
    log(text)
    for f in files:
        log(f"wrote {f}")
    return {"rows": rows, "timing": timing, "findings": found, "files": files, "text": text}


def add_reproduce_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Adds the `jaxmpc reproduce` options to `parser`."""
    parser.add_argument("--out", default="results/paper",
                        help="output folder for figures and tables (default: results/paper)")
    parser.add_argument("--quick", action="store_true",
                        help="short smoke version (each spec's [quick] settings)")
    parser.add_argument("--specs", default=str(DEFAULT_SPECS_DIR),
                        help="folder of the experiment specs (default: sweeps/paper)")
    parser.add_argument("--gains", choices=("auto", "grid"), default="auto",
                        help="PID gains: 'auto' = tuned file if present, else grid search; "
                             "'grid' = always grid search")
    parser.add_argument("--timing-calls", type=int, default=None,
                        help="calls per Table I timing (default 3000; quick 100)")
    return parser


def main_reproduce(args: argparse.Namespace) -> int:
    """Entry point of `jaxmpc reproduce`."""
    cmd = "jaxmpc reproduce" + (" --quick" if args.quick else "") + f" --out {args.out}"
    if args.gains != "auto":
        cmd += f" --gains {args.gains}"
    reproduce(args.out, quick=args.quick, specs_dir=args.specs, gains=args.gains,
              timing_calls=args.timing_calls, command=cmd)
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(main_reproduce(add_reproduce_arguments(argparse.ArgumentParser(
        prog="python -m jaxmpc.reproduce", description=__doc__)).parse_args()))
