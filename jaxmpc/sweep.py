"""Vmapped, sharded, resumable parameter sweeps from TOML specs.

A spec (see `sweeps/*.toml`) names the plant, backend, task, duration, the
controllers to compare, grid axes and Monte-Carlo distributions over named
parameters. Every variant is run under every controller. The whole spec is
validated before anything compiles.

Parameter names (an axis name is one of):
  Hp                          MPC prediction horizon (real; rounded by the spec author)
  model.<field>               relative error of the controller's model:
                              model = truth * (1 + value)
  plant.<field>               relative change of the truth (and of the model,
                              which follows the truth unless model.<field> is set too)
  model.geometry_mm           attachment-point error [mm] along a fixed random
                              pattern (robot; seeded by the spec's seed)
  payload.mass, payload.inertia   payload added to the end-effector (or the
                              pendulum tip) [kg], [kg m^2]
  payload.known               1 if the model includes the payload, else 0
  sensor.counts_per_rev       encoder resolution [counts/rev]
  sensor.noise_std            angle noise [rad]
  disturbance                 "prediction" or "parallel"   (static: a compile each)
  reference                   "linear" or "preview"        (static)
  servo_rate_hz               control rate [Hz]            (static)

Execution: variants run in fixed-size chunks through one jitted
`vmap(rollout)` per static group (compiled once per spec and group, not per
chunk; the last chunk is padded). Chunks are sharded over all local devices
along the variant axis. Each chunk is written atomically as its own Parquet
file; `--resume` skips finished chunks, so an interrupted sweep (Ctrl-C or
SIGKILL) ends bit-identical to an uninterrupted one. The final table,
`results.parquet`, has one row per (variant, controller).
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import os
import platform
import subprocess
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from jaxmpc import cable_robot, control, pendulum, pid, rollout as ro

STATUSES = ("ok", "diverged", "slack_cable", "fk_not_converged")
STATIC_AXES = {
    "disturbance": control.DISTURBANCE_MODES,
    "reference": control.REFERENCE_MODES,
    "servo_rate_hz": None,
}
DISTRIBUTIONS = ("uniform", "normal", "loguniform")
_RELATIVE_FIELDS = {
    "pendulum": ("mass", "com_distance", "inertia_pivot", "rotor_inertia", "torque_constant",
                 "viscous_friction", "coulomb_friction"),
    "cable_robot": ("mass", "inertia", "pulley_radius", "pulley_inertia", "viscous_friction",
                    "torque_constant"),
}
_SPECIAL = ("Hp", "model.geometry_mm", "payload.mass", "payload.inertia", "payload.known",
            "sensor.counts_per_rev", "sensor.noise_std")
_RANGES = {  # allowed ranges of axis values
    "Hp": (1.0, 10_000.0),
    "model.geometry_mm": (-100.0, 100.0),
    "payload.mass": (0.0, 100.0),
    "payload.inertia": (0.0, 10.0),
    "payload.known": (0.0, 1.0),
    "sensor.counts_per_rev": (1.0, 2.0**32),
    "sensor.noise_std": (0.0, 1.0),
    "servo_rate_hz": (1.0, 1e5),
}
_RELATIVE_RANGE = (-0.95, 10.0)


def parameter_names(plant: str) -> list[str]:
    """Every dynamic axis name allowed for `plant`."""
    rel = [f"{side}.{f}" for side in ("model", "plant") for f in _RELATIVE_FIELDS[plant]]
    special = [n for n in _SPECIAL if plant == "cable_robot" or n != "model.geometry_mm"]
    return special + rel


# ------------------------------------------------------------------- spec


@dataclass(frozen=True)
class Distribution:
    kind: str
    a: float
    b: float


@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep spec.

    Attributes:
      name, plant, backend, task, duration [s], seed.
      controllers: tuple of "mpc" / "pid".
      grid: {axis: tuple of values} (cartesian product).
      samples: Monte-Carlo draws per grid point.
      random: {axis: Distribution}.
      pid_gains: {"kp", "ki", "kd", "tau_f", "kb"} lists (per joint or scalar), or None.
        A gains_file's derivative / anti_windup modes are NOT read here: set
        them in [loop] (they must match the modes the gains were tuned with).
      loop: extra LoopConfig fields.
      chunk_size: variants per compiled call.
      source: the spec's text (stored beside the results).
    """

    name: str
    plant: str
    backend: str
    task: str
    duration: float
    seed: int
    controllers: tuple[str, ...]
    grid: dict
    samples: int
    random: dict
    pid_gains: dict | None
    loop: dict
    chunk_size: int
    source: str = field(default="", compare=False)

    @property
    def n_variants(self) -> int:
        return int(np.prod([len(v) for v in self.grid.values()] or [1])) * self.samples


_TOP_KEYS = {"sweep", "grid", "random", "pid", "loop"}
_SWEEP_KEYS = {"name", "plant", "backend", "task", "duration", "seed", "controllers",
               "samples", "chunk_size"}
_LOOP_TYPES = {"quantize": bool, "fk_iterations": int, "error_bound": (int, float),
               "settle_band": (int, float), "hp_max": int, "predictor": str, "derivative": str,
               "anti_windup": str, "Hc": int}
_LOOP_KEYS = set(_LOOP_TYPES)
_PID_KEYS = {"gains_file", "kp", "ki", "kd", "tau_f", "kb"}


def _fail(field_name: str, msg: str):
    raise ValueError(f"{field_name}: {msg}")


def _expect(table: dict, key: str, types, where: str, required: bool = True, default=None):
    if key not in table:
        if required:
            _fail(f"{where}.{key}", "missing")
        return default
    value = table[key]
    if isinstance(value, bool) and bool not in (types if isinstance(types, tuple) else (types,)):
        _fail(f"{where}.{key}", f"got {value!r}; expected {types}")
    if not isinstance(value, types):
        _fail(f"{where}.{key}", f"got {value!r} ({type(value).__name__}); expected {types}")
    return value


def _check_axis_value(name: str, value, plant: str) -> None:
    if name in STATIC_AXES and STATIC_AXES[name] is not None:
        if value not in STATIC_AXES[name]:
            _fail(f"grid.{name}", f"got {value!r}; expected one of {STATIC_AXES[name]}")
        return
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
        _fail(f"grid.{name}", f"got {value!r}; expected a finite number")
    lo, hi = _RANGES.get(name, _RELATIVE_RANGE)
    if not lo <= value <= hi:
        _fail(f"grid.{name}", f"got {value!r}; expected a value in [{lo:g}, {hi:g}]")


def _check_name(name: str, plant: str, where: str) -> None:
    allowed = parameter_names(plant) + list(STATIC_AXES)
    if name not in allowed:
        _fail(f"{where}.{name}", f"unknown parameter; allowed for {plant}: {', '.join(allowed)}")


def load_spec(path: str | Path) -> SweepSpec:
    """Reads and fully validates a sweep spec (nothing is compiled).

    Raises:
      ValueError: naming the offending field for an unknown key, a wrong type,
        an empty axis, an out-of-range value or an unknown parameter name.
    """
    text = Path(path).read_text()
    try:
        tree = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{Path(path).name}: not valid TOML: {e}") from None
    return parse_spec(tree, text, base_dir=Path(path).parent)


def parse_spec(tree: dict, source: str = "", base_dir: Path | None = None) -> SweepSpec:
    """Validates a parsed spec tree; see `load_spec`."""
    for key in tree:
        if key not in _TOP_KEYS:
            _fail(key, f"unknown table; allowed: {sorted(_TOP_KEYS)}")
    sw = _expect(tree, "sweep", dict, "spec")
    for key in sw:
        if key not in _SWEEP_KEYS:
            _fail(f"sweep.{key}", f"unknown key; allowed: {sorted(_SWEEP_KEYS)}")
    plant = _expect(sw, "plant", str, "sweep")
    if plant not in ro.PLANTS:
        _fail("sweep.plant", f"got {plant!r}; expected one of {ro.PLANTS}")
    backend = _expect(sw, "backend", str, "sweep", False, "jax")
    if backend not in ro.BACKENDS:
        _fail("sweep.backend", f"got {backend!r}; expected one of {ro.BACKENDS}")
    task = _expect(sw, "task", str, "sweep")
    if task not in control.TASKS:
        _fail("sweep.task", f"got {task!r}; expected one of {control.TASKS}")
    duration = float(_expect(sw, "duration", (int, float), "sweep"))
    if not 0 < duration <= 1000:
        _fail("sweep.duration", f"got {duration!r}; expected a value in (0, 1000] s")
    seed = _expect(sw, "seed", int, "sweep", False, 0)
    controllers = _expect(sw, "controllers", list, "sweep", False, ["mpc", "pid"])
    if not controllers:
        _fail("sweep.controllers", "empty; expected a non-empty list of 'mpc' / 'pid'")
    for c in controllers:
        if c not in ro.CONTROLLERS:
            _fail("sweep.controllers", f"got {c!r}; expected each in {ro.CONTROLLERS}")
    samples = _expect(sw, "samples", int, "sweep", False, 1)
    if not 1 <= samples <= 10**9:
        _fail("sweep.samples", f"got {samples}; expected an integer in [1, 1e9]")
    chunk = _expect(sw, "chunk_size", int, "sweep", False, 1024)
    if not 1 <= chunk <= 2**24:
        _fail("sweep.chunk_size", f"got {chunk}; expected an integer in [1, 16777216]")
    name = _expect(sw, "name", str, "sweep", False, "sweep")

    grid = {}
    for axis, values in tree.get("grid", {}).items():
        _check_name(axis, plant, "grid")
        if not isinstance(values, list):
            _fail(f"grid.{axis}", f"got {values!r}; expected a list of values")
        if not values:
            _fail(f"grid.{axis}", "empty axis; expected at least one value")
        for v in values:
            _check_axis_value(axis, v, plant)
        grid[axis] = tuple(values)

    random = {}
    for axis, dist in tree.get("random", {}).items():
        _check_name(axis, plant, "random")
        if axis in STATIC_AXES:
            _fail(f"random.{axis}", "a static axis can only be a grid axis")
        if axis in grid:
            _fail(f"random.{axis}", "already a grid axis")
        if not isinstance(dist, dict):
            _fail(f"random.{axis}", "expected a table like {dist = 'uniform', low = 0, high = 1}")
        kind = _expect(dist, "dist", str, f"random.{axis}")
        if kind not in DISTRIBUTIONS:
            _fail(f"random.{axis}.dist", f"got {kind!r}; expected one of {DISTRIBUTIONS}")
        keys = ("mean", "std") if kind == "normal" else ("low", "high")
        extra = set(dist) - {"dist", *keys}
        if extra:
            _fail(f"random.{axis}.{sorted(extra)[0]}", f"unknown key; expected {keys}")
        a, b = (float(_expect(dist, k, (int, float), f"random.{axis}")) for k in keys)
        if kind == "normal":
            if not b >= 0:
                _fail(f"random.{axis}.std", f"got {b}; expected >= 0")
            _check_axis_value(axis, a, plant)
        else:
            if not a <= b:
                _fail(f"random.{axis}.high", f"got {b}; expected >= low = {a}")
            if kind == "loguniform" and not a > 0:
                _fail(f"random.{axis}.low", f"got {a}; expected > 0 for loguniform")
            _check_axis_value(axis, a, plant)
            _check_axis_value(axis, b, plant)
        random[axis] = Distribution(kind, a, b)

    loop = dict(tree.get("loop", {}))
    for key in loop:
        if key not in _LOOP_KEYS:
            _fail(f"loop.{key}", f"unknown key; allowed: {sorted(_LOOP_KEYS)}")
        _expect(loop, key, _LOOP_TYPES[key], "loop")
    if not 1 <= loop.get("fk_iterations", 3) <= 50:
        _fail("loop.fk_iterations", f"got {loop['fk_iterations']}; expected an integer in [1, 50]")
    if not 1 <= loop.get("hp_max", 64) <= 4096:
        _fail("loop.hp_max", f"got {loop['hp_max']}; expected an integer in [1, 4096]")
    if loop.get("predictor", "published") not in ("published", "eq20"):
        _fail("loop.predictor", f"got {loop['predictor']!r}; expected 'published' or 'eq20'")
    try:
        loop_config(plant, task, "mpc", duration, 500.0, backend, loop)
    except (TypeError, ValueError) as e:
        _fail("loop", str(e))

    pid_gains = None
    if "pid" in tree:
        pid_gains = _parse_pid(tree["pid"], plant, base_dir)
    return SweepSpec(name, plant, backend, task, duration, seed, tuple(controllers), grid,
                     samples, random, pid_gains, loop, chunk, source)


def _parse_pid(table: dict, plant: str, base_dir: Path | None) -> dict:
    for key in table:
        if key not in _PID_KEYS:
            _fail(f"pid.{key}", f"unknown key; allowed: {sorted(_PID_KEYS)}")
    n = 1 if plant == "pendulum" else cable_robot.N_CABLES
    if "gains_file" in table:
        path = Path(table["gains_file"])
        if not path.is_absolute() and base_dir is not None:
            path = base_dir / path
        if not path.exists():
            _fail("pid.gains_file", f"no such file: {path}")
        table = {**tomllib.loads(path.read_text()).get("pid", {}), **{
            k: v for k, v in table.items() if k != "gains_file"}}
    gains = {}
    for key in ("kp", "ki", "kd", "tau_f", "kb"):
        value = table.get(key, 0.0 if key in ("tau_f", "kb") else None)
        if value is None:
            _fail(f"pid.{key}", "missing")
        arr = np.asarray(value, dtype=np.float64)
        if arr.shape not in ((), (n,)) or not np.all(np.isfinite(arr)) or np.any(arr < 0):
            _fail(f"pid.{key}", f"got {value!r}; expected a number or {n} numbers, finite, >= 0")
        gains[key] = np.broadcast_to(arr, (n,)).tolist()
    return gains


# --------------------------------------------------------------- variants


def variant_table(spec: SweepSpec) -> dict[str, np.ndarray]:
    """Every variant's axis values: {axis: (V,) array}, deterministic in the spec.

    Rows enumerate the grid's cartesian product (last axis fastest), each
    repeated `samples` times with independent draws of the random axes.
    """
    names = list(spec.grid)
    combos = list(itertools.product(*spec.grid.values())) or [()]
    table: dict[str, Any] = {}
    for i, axis in enumerate(names):
        col = [c[i] for c in combos for _ in range(spec.samples)]
        table[axis] = np.asarray(col, dtype=object if axis in STATIC_AXES and isinstance(
            col[0], str) else np.float64)
    rng = np.random.default_rng(spec.seed)
    n = spec.n_variants
    for axis, d in spec.random.items():
        if d.kind == "uniform":
            table[axis] = rng.uniform(d.a, d.b, n)
        elif d.kind == "normal":
            lo, hi = _RANGES.get(axis, _RELATIVE_RANGE)
            table[axis] = np.clip(rng.normal(d.a, d.b, n), lo, hi)
        else:
            table[axis] = np.exp(rng.uniform(np.log(d.a), np.log(d.b), n))
    table["variant"] = np.arange(n)
    return table


def loop_config(plant, task, controller, duration, servo_rate_hz, backend, loop, **static):
    """The LoopConfig of one static group."""
    return ro.LoopConfig(plant=plant, task=task, controller=controller, duration=duration,
                         Ts=1.0 / float(servo_rate_hz), backend=backend, **loop, **static)


def _geometry_pattern(seed: int, dtype) -> jax.Array:
    """Unit-RMS (12, 3) direction pattern for the attachment-point errors."""
    rng = np.random.default_rng(seed + 7919)
    pattern = rng.normal(size=(2 * cable_robot.N_CABLES, 3))
    return jnp.asarray(pattern / np.sqrt(np.mean(pattern**2)), dtype)


def _relative(p, values: dict, prefix: str):
    changes = {}
    for name, v in values.items():
        if not name.startswith(prefix):
            continue
        f = name[len(prefix):]
        if f == "inertia":
            changes["inertia_diag"] = p.inertia_diag * (1 + v)
        elif f in _RELATIVE_FIELDS["pendulum"] + _RELATIVE_FIELDS["cable_robot"]:
            changes[f] = getattr(p, f) * (1 + v)
    return dataclasses.replace(p, **changes)


def _with_payload(plant: str, p, mass, inertia):
    if plant == "pendulum":
        # A point payload at the tip, one com_distance beyond... kept simple:
        # added at the centre of mass, so m l_c and the pivot inertia grow.
        return dataclasses.replace(p, mass=p.mass + mass,
                                   inertia_pivot=p.inertia_pivot + inertia + mass * p.com_distance**2)
    return dataclasses.replace(p, mass=p.mass + mass, inertia_diag=p.inertia_diag + inertia)


def build_scenario(spec: SweepSpec, cfg: ro.LoopConfig, base: ro.Scenario, values: dict):
    """The Scenario of one variant (traced values; used inside vmap)."""
    plant = _relative(base.plant, values, "plant.")
    model = _relative(plant, values, "model.")
    # model.<f> given: relative to the (changed) truth; otherwise model = truth.
    pm, pi = values.get("payload.mass", 0.0), values.get("payload.inertia", 0.0)
    known = values.get("payload.known", 0.0)
    plant = _with_payload(spec.plant, plant, pm, pi)
    model = _with_payload(spec.plant, model, known * pm, known * pi)
    if "model.geometry_mm" in values:
        offsets = 1e-3 * values["model.geometry_mm"] * _geometry_pattern(spec.seed, model.b.dtype)
        model = dataclasses.replace(model, a_local=model.a_local + offsets[:6],
                                    b=model.b + offsets[6:])
    mpc_params = base.mpc._replace(Hp=values.get("Hp", base.mpc.Hp))
    sensor = ro.SensorParams(values.get("sensor.counts_per_rev", base.sensor.counts_per_rev),
                             values.get("sensor.noise_std", base.sensor.noise_std))
    key = jax.random.fold_in(base.key, values["variant"].astype(jnp.uint32))
    return base._replace(plant=plant, model=model, mpc=mpc_params, sensor=sensor, key=key)


def base_scenario(spec: SweepSpec, cfg: ro.LoopConfig) -> ro.Scenario:
    gains = None
    if spec.pid_gains is not None:
        dtype = jnp.result_type(float)
        g = {k: jnp.asarray(v, dtype) for k, v in spec.pid_gains.items()}
        gains = pid.PIDGains(g["kp"], g["ki"], g["kd"], g["tau_f"],
                             g["kb"] if "kb" in g else jnp.zeros_like(g["kp"]))
    return ro.default_scenario(cfg, gains=gains, seed=spec.seed)


# ------------------------------------------------------------------ metrics


def metric_columns(m: ro.Metrics, cfg: ro.LoopConfig) -> dict[str, np.ndarray]:
    """Flattens batched Metrics (V, ...) into table columns, with the status."""
    cols = {
        "rms_error": np.mean(m.rms_error, axis=-1),
        "rms_error_worst": np.max(m.rms_error, axis=-1),
        "max_error": np.max(m.max_error, axis=-1),
        "sse": np.asarray(m.sse),
        "overshoot": np.max(m.overshoot, axis=-1),
        "settling_time": np.asarray(m.settling_time),
        "rms_current": np.mean(m.rms_current, axis=-1),
        "rms_du": np.mean(m.rms_du, axis=-1),
        "min_tension": np.asarray(m.min_tension),
        "max_fk_residual": np.asarray(m.max_fk_residual),
        "diverged": np.asarray(m.diverged),
    }
    cols = {k: np.asarray(v, np.float64) if k != "diverged" else v for k, v in cols.items()}
    status = np.full(cols["sse"].shape, "ok", dtype=object)
    status[cols["min_tension"] < 0] = "slack_cable"
    status[cols["max_fk_residual"] > cfg.fk_tolerance] = "fk_not_converged"
    status[cols["diverged"]] = "diverged"
    cols["status"] = status
    return cols


# ---------------------------------------------------------------- execution


def _devices_mesh():
    devices = jax.local_devices()
    mesh = jax.sharding.Mesh(np.asarray(devices), ("variants",))
    return mesh, jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("variants"))


def make_chunk_runner(spec: SweepSpec, cfg: ro.LoopConfig, dynamic_axes: list[str]):
    """One jitted, vmapped function {axis: (C,)} -> Metrics (C, ...), compiled once."""
    base = base_scenario(spec, cfg)

    def one(values):
        return ro.rollout(cfg, build_scenario(spec, cfg, base, values))

    return jax.jit(jax.vmap(one))


def _groups(spec: SweepSpec, table: dict) -> list[tuple[dict, np.ndarray]]:
    """Static groups: ({static axis: value}, row indices), in a fixed order."""
    static = [a for a in STATIC_AXES if a in spec.grid]
    if not static:
        return [({}, np.arange(spec.n_variants))]
    keys = list(zip(*[table[a] for a in static]))
    out = []
    for combo in dict.fromkeys(keys):
        rows = np.asarray([i for i, k in enumerate(keys) if k == combo])
        out.append((dict(zip(static, combo)), rows))
    return out


def _write_atomic(path: Path, write) -> None:
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    write(tmp)
    with open(tmp, "rb+") as f:
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _git_commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                              cwd=Path(__file__).parent, timeout=5).stdout.strip() or "unknown"
    except Exception:  # noqa: BLE001 - metadata only
        return "unknown"


def _metadata(spec: SweepSpec) -> dict:
    import importlib.metadata as md

    versions = {}
    for pkg in ("jax", "jaxlib", "numpy", "optax", "mujoco", "mujoco-mjx", "pyarrow"):
        try:
            versions[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            versions[pkg] = None
    return {
        "spec": spec.source,
        "seed": spec.seed,
        "n_variants": spec.n_variants,
        "controllers": list(spec.controllers),
        "chunk_size": spec.chunk_size,
        "versions": versions,
        "git_commit": _git_commit(),
        "devices": [str(d) for d in jax.local_devices()],
        "platform": platform.platform(),
        "x64": bool(jax.config.jax_enable_x64),
    }


@dataclass
class SweepResult:
    out_dir: Path
    table_path: Path
    rows: int
    seconds: float
    variant_steps_per_s: float


def run_sweep(spec: SweepSpec, out_dir: str | Path, *, resume: bool = False, force: bool = False,
              progress: bool = True,
              chunk_filter: Callable[[int], bool] | None = None) -> SweepResult:
    """Runs (or resumes) a sweep and writes `out_dir/results.parquet`.

    Args:
      spec: a validated SweepSpec.
      out_dir: results folder; refused if it exists unless `resume` or `force`.
      resume: skip chunks already written by an earlier, interrupted run.
      force: delete an existing output first.
      chunk_filter: run only the chunks whose index it accepts (the share of one
        process when several hosts split a sweep; see the README).
    """
    import shutil

    import pyarrow as pa
    import pyarrow.parquet as pq
    from tqdm import tqdm

    out = Path(out_dir)
    chunks_dir = out / "chunks"
    if out.exists() and not resume:
        if not force:
            raise FileExistsError(f"{out} exists; pass --resume to continue it or --force to overwrite")
        shutil.rmtree(out)
    if resume and (out / "meta.json").exists():
        old = json.loads((out / "meta.json").read_text())
        if old["spec"] != spec.source or old["chunk_size"] != spec.chunk_size:
            raise ValueError(f"{out}: was written by a different spec or chunk size; "
                             "use --force to start over")
    chunks_dir.mkdir(parents=True, exist_ok=True)
    meta = _metadata(spec)
    _write_atomic(out / "meta.json", lambda p: p.write_text(json.dumps(meta, indent=2)))

    table = variant_table(spec)
    dynamic_axes = [a for a in list(spec.grid) + list(spec.random) if a not in STATIC_AXES]
    mesh, sharding = _devices_mesh()
    n_dev = len(jax.local_devices())
    chunk = max(n_dev, (spec.chunk_size // n_dev) * n_dev)
    dtype = jnp.result_type(float)

    jobs = []  # (chunk file, controller, static, rows)
    for controller in spec.controllers:
        for static, rows in _groups(spec, table):
            for start in range(0, len(rows), chunk):
                tag = "_".join([controller] + [f"{k}-{v}" for k, v in static.items()])
                jobs.append((chunks_dir / f"{tag}_{start // chunk:06d}.parquet", controller,
                             static, rows[start:start + chunk]))
    todo = [j for i, j in enumerate(jobs)
            if not j[0].exists() and (chunk_filter is None or chunk_filter(i))]
    total_rows = sum(len(j[3]) for j in todo)
    runners: dict = {}
    t0 = time.perf_counter()
    bar = tqdm(total=total_rows, unit="variant", disable=not progress, desc=spec.name)
    done_steps = 0
    for path, controller, static, rows in todo:
        rate = float(static.get("servo_rate_hz", 500.0))
        extra = {k: v for k, v in static.items() if k != "servo_rate_hz"}
        cfg = loop_config(spec.plant, spec.task, controller, spec.duration, rate, spec.backend,
                          spec.loop, **extra)
        key = (controller, tuple(static.items()))
        if key not in runners:
            runners[key] = make_chunk_runner(spec, cfg, dynamic_axes)
        padded = np.concatenate([rows, np.full(chunk - len(rows), rows[-1])])
        values = {a: jax.device_put(jnp.asarray(table[a][padded], dtype), sharding)
                  for a in dynamic_axes}
        values["variant"] = jax.device_put(jnp.asarray(padded, jnp.int32), sharding)
        metrics = jax.block_until_ready(runners[key](values))
        metrics = jax.tree_util.tree_map(lambda x: np.asarray(x)[: len(rows)], metrics)
        cols = {"variant": rows, "controller": np.full(len(rows), controller, dtype=object)}
        for a in spec.grid:
            cols[a] = table[a][rows]
        for a in spec.random:
            cols[a] = table[a][rows]
        cols.update(metric_columns(metrics, cfg))
        arrow = pa.table({k: pa.array(list(v) if np.asarray(v).dtype == object else v)
                          for k, v in cols.items()})
        _write_atomic(path, lambda p: pq.write_table(arrow, p))
        done_steps += len(rows) * cfg.n_steps
        bar.update(len(rows))
    bar.close()
    seconds = time.perf_counter() - t0
    finished = all(j[0].exists() for j in jobs)
    table_path = out / "results.parquet"
    if finished:
        parts = [pq.read_table(j[0]) for j in jobs]
        combined = pa.concat_tables(parts, promote_options="default")
        _write_atomic(table_path, lambda p: pq.write_table(combined, p))
    return SweepResult(out, table_path, spec.n_variants * len(spec.controllers), seconds,
                       done_steps / max(seconds, 1e-9))
