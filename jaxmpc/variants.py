"""One vocabulary for what varies between closed-loop variants, used by every command.

A *variant* is a dict of axis values {axis name: number or string}. `apply` turns it
into a `Scenario` from a base scenario; a `VariantSpec` (grid axes x random axes x
samples, seeded) enumerates them. `jaxmpc sweep`, `jaxmpc tune`, `jaxmpc stability`
and `jaxmpc reproduce` all go through these two, so "payload 0.05 kg" is the same plant
everywhere.

Axis names:
  Hp                         MPC prediction horizon (real)
  model.<field>              relative error of the controller's model:
                             model = truth * (1 + value)
  plant.<field>              relative change of the truth; the model follows the
                             truth unless model.<field> is set too
  model.geometry_mm          attachment-point error [mm] along a fixed random pattern
                             (robot; seeded by the spec's seed)
  payload.mass               payload [kg]: robot, at the platform's centre of mass;
                             pendulum, a point mass at the link's tip (`tip_distance`)
  payload.inertia            the payload's own inertia about its centre [kg m^2]
  payload.known              1 if the model includes the payload, else 0
  sensor.counts_per_rev      encoder resolution [counts/rev]
  sensor.noise_std           angle noise [rad]
  disturbance, reference,    static axes (grid only; each value compiles its own loop):
  servo_rate_hz              "prediction"/"parallel", "linear"/"preview", control rate [Hz]
The relative fields of each plant are `registry.get(plant).relative_fields`. A relative
error scales exactly its one field; nothing is clamped, so a combination may leave the
physical range (a pendulum's pivot inertia below m l_c^2, say): the ODE stays defined.

Row order (deterministic in the spec): static grid axes outermost, then the other
grid axes (last fastest), then `samples` repeats. So every static group is one
contiguous block of rows, and any row's values can be computed from its index alone
(`rows`), without building the whole table: the random axes are drawn from
`jax.random.fold_in(PRNGKey(seed), row)`, independent of chunking.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Mapping

import jax
import jax.numpy as jnp
import numpy as np

from jaxmpc import control
from jaxmpc.io.schema import (Choice, Field, ListOf, Number, SpecError, Table, did_you_mean)
from jaxmpc.plants import registry
from jaxmpc.plants.cable_robot import N_CABLES
from jaxmpc.rollout import Scenario, SensorParams

STATIC_AXES: dict[str, tuple[str, ...] | None] = {
    "disturbance": control.DISTURBANCE_MODES,
    "reference": control.REFERENCE_MODES,
    "servo_rate_hz": None,
}
DISTRIBUTIONS = ("uniform", "normal", "loguniform", "lognormal")
SPECIAL_RANGES = {  # allowed values of the special axes
    "Hp": (1.0, 10_000.0),
    "model.geometry_mm": (-100.0, 100.0),
    "payload.mass": (0.0, 100.0),
    "payload.inertia": (0.0, 10.0),
    "payload.known": (0.0, 1.0),
    "sensor.counts_per_rev": (1.0, 2.0**32),
    "sensor.noise_std": (0.0, 1.0),
    "servo_rate_hz": (1.0, 1e5),
}
RELATIVE_RANGE = (-0.95, 10.0)
"""Allowed relative errors: down to 5 % of nominal, up to 11x."""


def parameter_names(plant: str) -> list[str]:
    """Every dynamic axis name allowed for `plant`."""
    kind = registry.get(plant)
    special = [n for n in SPECIAL_RANGES if n not in STATIC_AXES
               and (n != "model.geometry_mm" or kind.name == "cable_robot")]
    return special + [f"{side}.{f}" for side in ("model", "plant") for f in kind.relative_fields]


def axis_range(name: str) -> tuple[float, float]:
    """(lo, hi) of a numeric axis."""
    return SPECIAL_RANGES.get(name, RELATIVE_RANGE)


# ------------------------------------------------------------------ specs


@dataclass(frozen=True)
class Distribution:
    """A random axis: uniform(a=low, b=high), normal(a=mean, b=std) (clipped to the
    axis range), loguniform(a=low, b=high), or lognormal(b=sigma): the *factor*
    1 + value = exp(sigma N(0, 1)), for relative errors."""

    kind: str
    a: float
    b: float


@dataclass(frozen=True)
class VariantSpec:
    """Grid axes x random axes x samples, for one plant (see the module docstring).

    Attributes:
      plant: plant name.
      grid: {axis: tuple of values} (cartesian product).
      random: {axis: Distribution}.
      samples: draws per grid point.
      seed: seeds the random axes, the noise keys and the geometry pattern.
    """

    plant: str
    grid: Mapping[str, tuple] = field(default_factory=dict)
    random: Mapping[str, Distribution] = field(default_factory=dict)
    samples: int = 1
    seed: int = 0

    @property
    def static_axes(self) -> list[str]:
        return [a for a in self.grid if a in STATIC_AXES]

    @property
    def dynamic_axes(self) -> list[str]:
        return [a for a in list(self.grid) + list(self.random) if a not in STATIC_AXES]

    @property
    def has_noise(self) -> bool:
        """True if some variant's sensor.noise_std may be nonzero (the loop must
        then draw noise: `LoopConfig.sensor_noise`)."""
        if "sensor.noise_std" in self.random:
            return True
        return any(float(v) != 0 for v in self.grid.get("sensor.noise_std", ()))

    @property
    def n_variants(self) -> int:
        return math.prod(len(v) for v in self.grid.values()) * self.samples

    def _order(self) -> list[str]:
        return self.static_axes + [a for a in self.grid if a not in STATIC_AXES]

    def groups(self) -> list[tuple[dict, range]]:
        """Static groups: ({static axis: value}, contiguous rows), in row order."""
        static = self.static_axes
        sizes = [len(self.grid[a]) for a in static]
        n_groups = math.prod(sizes)
        per = self.n_variants // n_groups
        out = []
        for g in range(n_groups):
            idx = np.unravel_index(g, sizes) if static else ()
            out.append(({a: self.grid[a][i] for a, i in zip(static, idx)},
                        range(g * per, (g + 1) * per)))
        return out

    def rows(self, rows: np.ndarray) -> dict[str, np.ndarray]:
        """The axis values of the given row indices: {axis: (R,) array}, plus
        "variant" (the row indices)."""
        rows = np.asarray(rows, np.int64)
        order = self._order()
        sizes = [len(self.grid[a]) for a in order]
        point = rows // self.samples
        out: dict[str, np.ndarray] = {}
        idx = np.unravel_index(point, sizes) if order else ()
        for axis, i in zip(order, idx):
            values = self.grid[axis]
            dtype = object if isinstance(values[0], str) else np.float64
            out[axis] = np.asarray(values, dtype=dtype)[i]
        if self.random:
            keys = jax.vmap(jax.random.fold_in, (None, 0))(
                jax.random.PRNGKey(self.seed), jnp.asarray(rows, jnp.uint32))
            for j, (axis, d) in enumerate(self.random.items()):
                draw = np.asarray(jax.vmap(lambda k: _draw(d, jax.random.fold_in(k, j)))(keys),
                                  np.float64)
                lo, hi = axis_range(axis)
                out[axis] = np.clip(draw, lo, hi) if d.kind in ("normal", "lognormal") else draw
        out["variant"] = rows
        return out

    def table(self) -> dict[str, np.ndarray]:
        """Every variant's axis values (small sets only: see `rows`)."""
        return self.rows(np.arange(self.n_variants))


def _draw(d: Distribution, key) -> jax.Array:
    # Drawn in float32 on purpose: the same numbers under float32 and float64 runs.
    u = jax.random.uniform(key, (), jnp.float32)
    n = jax.random.normal(key, (), jnp.float32)
    if d.kind == "uniform":
        return d.a + (d.b - d.a) * u
    if d.kind == "loguniform":
        return jnp.exp(jnp.log(d.a) + (jnp.log(d.b) - jnp.log(d.a)) * u)
    if d.kind == "normal":
        return d.a + d.b * n
    return jnp.expm1(d.b * n)  # lognormal factor exp(sigma N) = 1 + value


# ---------------------------------------------------------------- schema


def _axis_value(name: str, plant: str) -> Field:
    if name in STATIC_AXES and STATIC_AXES[name] is not None:
        return Choice(STATIC_AXES[name])
    lo, hi = axis_range(name)
    return Number(lo, hi)


def _axis_problem(plant: str, random: bool):
    allowed = parameter_names(plant) + ([] if random else list(STATIC_AXES))

    def problem(name: str) -> str | None:
        if name in allowed:
            return None
        if random and name in STATIC_AXES:
            return "a grid axis (a static axis cannot be random)"
        return f"an axis name for {plant}: {', '.join(allowed)}{did_you_mean(name, allowed)}"

    return problem


_DIST_KEYS = {"uniform": ("low", "high"), "loguniform": ("low", "high"),
              "normal": ("mean", "std"), "lognormal": ("sigma",)}


class _AnyValue(Field):
    """A raw TOML value, checked later by `parse` (distribution tables)."""

    def describe(self) -> str:
        return "a value"

    def check(self, value, path, source):
        return value


def schema(plant: str) -> dict[str, Field]:
    """The fields `grid`, `random`, `samples`, `seed` of a variant set for `plant`."""
    def grid_values(axis: str) -> Field:
        return ListOf(_axis_value(axis, plant), unique=True)

    return {
        "grid": Table(keys=_axis_problem(plant, False), values=grid_values, default={}),
        "random": Table(keys=_axis_problem(plant, True), values=_AnyValue(), default={}),
        "samples": Number(1, 10**9, integer=True, default=1),
        "seed": Number(0, 2**31 - 1, integer=True, default=0),
    }


def _distribution(axis: str, table: Any, source: str, where: str) -> Distribution:
    kinds = Choice(DISTRIBUTIONS)
    if not isinstance(table, dict) or "dist" not in table:
        raise SpecError(source, where, repr(table),
                        "a table like {dist = 'uniform', low = 0, high = 1}")
    kind = kinds.check(table["dist"], f"{where}.dist", source)
    keys = _DIST_KEYS[kind]
    lo, hi = axis_range(axis)
    fields = {"dist": kinds}
    for k in keys:
        fields[k] = Number(0.0, None) if k in ("std", "sigma") else Number(lo, hi, lo_open=(
            kind == "loguniform" and k == "low" and lo <= 0.0))
    values = Table(fields).check(table, where, source)
    if kind in ("uniform", "loguniform") and values["high"] < values["low"]:
        raise SpecError(source, f"{where}.high", repr(values["high"]),
                        f"a value >= low = {values['low']:g}")
    if kind == "loguniform" and values["low"] <= 0:
        raise SpecError(source, f"{where}.low", repr(values["low"]), "a value > 0 (loguniform)")
    a, b = ((0.0, values["sigma"]) if kind == "lognormal"
            else (values[keys[0]], values[keys[1]]))
    return Distribution(kind, float(a), float(b))


def parse(values: Mapping[str, Any], plant: str, source: str, where: str = "") -> VariantSpec:
    """A VariantSpec from the fields of `schema(plant)`, already validated
    (`where`: the table's dotted path in the file, for messages)."""
    prefix = f"{where}." if where else ""
    grid = {axis: tuple(v) for axis, v in values["grid"].items()}
    random = {}
    for axis, table in values["random"].items():
        if axis in grid:
            raise SpecError(source, f"{prefix}random.{axis}", "an axis already in the grid",
                            "each axis in either grid or random")
        random[axis] = _distribution(axis, table, source, f"{prefix}random.{axis}")
    return VariantSpec(plant, grid, random, int(values["samples"]), int(values["seed"]))


# ---------------------------------------------------------------- scenarios


def geometry_pattern(seed: int, dtype) -> jax.Array:
    """Unit-RMS (12, 3) direction pattern for the attachment-point errors."""
    rng = np.random.default_rng(seed + 7919)
    pattern = rng.normal(size=(2 * N_CABLES, 3))
    return jnp.asarray(pattern / np.sqrt(np.mean(pattern**2)), dtype)


def _scaled(kind: registry.PlantKind, p: Any, values: Mapping[str, Any], prefix: str) -> Any:
    changes = {}
    for name, v in values.items():
        if name.startswith(prefix) and name[len(prefix):] in kind.relative_fields:
            attr = kind.relative_fields[name[len(prefix):]]
            changes[attr] = getattr(p, attr) * (1 + v)
    return dataclasses.replace(p, **changes)


def with_payload(plant: str, p: Any, mass, inertia=0.0) -> Any:
    """`p` carrying a payload of `mass` [kg] with its own `inertia` [kg m^2]
    (see the module docstring for where each plant carries it)."""
    return registry.get(plant).add_payload(p, mass, inertia)


def apply(plant: str, base: Scenario, values: Mapping[str, Any], seed: int = 0) -> Scenario:
    """The Scenario of one variant: `base` changed by the axis `values` (traced
    values welcome; "variant" (the row index) keys the sensor noise).

    Order: plant.<f> scales the truth; model.<f> scales the (changed) truth,
    otherwise the model equals the truth; then the payload (known to the model
    only in proportion to payload.known); then the geometry error.
    """
    kind = registry.get(plant)
    truth = _scaled(kind, base.plant, values, "plant.")
    model = _scaled(kind, truth, values, "model.")
    pm, pi = values.get("payload.mass", 0.0), values.get("payload.inertia", 0.0)
    known = values.get("payload.known", 0.0)
    truth = kind.add_payload(truth, pm, pi)
    model = kind.add_payload(model, known * pm, known * pi)
    if "model.geometry_mm" in values:
        offsets = 1e-3 * values["model.geometry_mm"] * geometry_pattern(seed, model.b.dtype)
        model = dataclasses.replace(model, a_local=model.a_local + offsets[:N_CABLES],
                                    b=model.b + offsets[N_CABLES:])
    sensor = SensorParams(values.get("sensor.counts_per_rev", base.sensor.counts_per_rev),
                          values.get("sensor.noise_std", base.sensor.noise_std))
    key = base.key
    if "variant" in values:
        key = jax.random.fold_in(base.key, jnp.asarray(values["variant"]).astype(jnp.uint32))
    return base._replace(plant=truth, model=model, sensor=sensor, key=key,
                         mpc=base.mpc._replace(Hp=jnp.asarray(values.get("Hp", base.mpc.Hp),
                                                              base.mpc.Hp.dtype)))


def check_sensor_noise(spec: VariantSpec, sensor_noise: bool, base: Scenario | None = None
                       ) -> None:
    """ValueError when `spec` (or the `base` scenario its variants start from) sets
    sensor noise that a loop with `sensor_noise` False (`LoopConfig.sensor_noise`)
    would silently skip."""
    noisy = spec.has_noise or (base is not None and bool(np.any(np.asarray(base.sensor.noise_std))))
    if noisy and not sensor_noise:
        raise ValueError("sensor_noise: got False, but the variants set sensor.noise_std; "
                         "expected True (the loop must draw their noise)")


def scenario_batch(spec: VariantSpec, base: Scenario, rows: np.ndarray | None = None
                   ) -> tuple[Scenario, dict[str, np.ndarray]]:
    """(Scenario with a leading axis over `rows` (default: all), their axis values)
    for the dynamic axes of `spec` (the static axes must be applied by the caller)."""
    table = spec.table() if rows is None else spec.rows(rows)
    dtype = base.plant.mass.dtype
    values = {a: jnp.asarray(table[a], dtype) for a in spec.dynamic_axes}
    values["variant"] = jnp.asarray(table["variant"], jnp.int32)
    batch = jax.vmap(lambda v: apply(spec.plant, base, v, spec.seed))(values)
    return batch, table


__all__ = ["DISTRIBUTIONS", "Distribution", "RELATIVE_RANGE", "SPECIAL_RANGES", "STATIC_AXES",
           "VariantSpec", "apply", "axis_range", "check_sensor_noise", "geometry_pattern",
           "parameter_names", "parse", "scenario_batch", "schema", "with_payload"]
