"""Sweep specs: the schema, validation, and what a spec fixes for every variant.

A spec (see `sweeps/*.toml`) names the plant, backend, task, duration, the
controllers to compare, grid axes and Monte-Carlo distributions over the axes of
`jaxmpc.variants` (every axis name is listed there), PID and MPC gains (inline or from
a gains file, whose modes then fix the loop's), and `[loop]` settings. The whole spec
is validated before anything compiles; every error has the one shape of
`jaxmpc.io.schema`.

    [sweep]  name, plant, backend, task, duration, controllers, samples, seed,
             chunk_size, stream
    [grid]   axis = [values...]          [random]  axis = {dist = ..., ...}
    [pid]    gains_file | kp, ki, kd, tau_f, kb, derivative, anti_windup
    [mpc]    gains_file | Hp, lam
    [loop]   quantize, fk_iterations, error_bound, settle_band, hp_max, predictor,
             derivative, anti_windup, Hc
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import jax.numpy as jnp

from jaxmpc import rollout as ro
from jaxmpc import variants
from jaxmpc.io import fields as F
from jaxmpc.io.gains import Gains
from jaxmpc.io.schema import Flag, Name, Number, SpecError, Table, validate
from jaxmpc.io.toml import parse_toml
from jaxmpc.plants import registry

STATIC_AXES = variants.STATIC_AXES
parameter_names = variants.parameter_names


@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep spec.

    Attributes:
      name: plain name of the results folder (inside --out).
      plant, backend, task, duration [s].
      controllers: tuple of "mpc" / "pid".
      variants: the variant set (grid x random x samples, seeded).
      pid: PID gains (modes included) or None for the starting gains.
      mpc: MPC settings (H_p, lambda, modes) or None for the paper's horizon.
      loop: LoopConfig fields (the gains' modes merged in).
      chunk_size: variants per compiled call.
      stream: assemble and report the results without holding them in memory.
      source: the spec's text (stored beside the results).
      base_dir: the folder its relative paths (gains files) resolve from.
    """

    name: str
    plant: str
    backend: str
    task: str
    duration: float
    controllers: tuple[str, ...]
    variants: variants.VariantSpec
    pid: Gains | None
    mpc: Gains | None
    loop: dict
    chunk_size: int
    stream: bool = False
    source: str = field(default="", compare=False)
    base_dir: Path | None = field(default=None, compare=False)

    @property
    def grid(self) -> dict:
        return dict(self.variants.grid)

    @property
    def random(self) -> dict:
        return dict(self.variants.random)

    @property
    def samples(self) -> int:
        return self.variants.samples

    @property
    def seed(self) -> int:
        return self.variants.seed

    @property
    def n_variants(self) -> int:
        return self.variants.n_variants


def schema(plant: str) -> Table:
    """The schema of a sweep spec for `plant`."""
    v = variants.schema(plant)
    return Table({
        "sweep": Table({
            "name": Name(default="sweep"),
            "plant": F.PLANT,
            "backend": F.BACKEND,
            "task": F.TASK,
            "duration": Number(0.0, 1000.0, lo_open=True, unit="s"),
            "seed": v["seed"],
            "controllers": F.CONTROLLER_LIST,
            "samples": v["samples"],
            "chunk_size": Number(1, 2**24, integer=True, default=1024),
            "stream": Flag(default=False),
        }),
        "grid": v["grid"],
        "random": v["random"],
        "pid": F.PID_TABLE,
        "mpc": F.MPC_TABLE,
        "loop": F.LOOP_TABLE,
    })


def plant_of(tree: Any, source: str, table: str) -> str:
    """The plant a spec names in `[table] plant` (checked first: the rest of the
    schema depends on it)."""
    section = tree.get(table) if isinstance(tree, dict) else None
    if not isinstance(section, dict):
        raise SpecError(source, table, "nothing (the table is missing)", f"a [{table}] table")
    if "plant" not in section:
        raise SpecError(source, f"{table}.plant", "nothing (the key is missing)",
                        F.PLANT.describe())
    return F.PLANT.check(section["plant"], f"{table}.plant", source)


def load_spec(path: str | Path) -> SweepSpec:
    """Reads and fully validates a sweep spec (nothing is compiled).

    Raises:
      SpecError (a ValueError): "<file>: <field>: got ...; expected ...".
    """
    path = Path(path)
    text = path.read_text()
    return parse_spec(parse_toml(text, path.name), text, base_dir=path.parent, source=path.name)


def parse_spec(tree: dict, text: str = "", base_dir: Path | None = None,
               source: str = "<spec>") -> SweepSpec:
    """Validates a parsed spec tree; see `load_spec`."""
    plant = plant_of(tree, source, "sweep")
    values = validate(tree, schema(plant), source)
    sw = values["sweep"]
    try:
        registry.check_backend(plant, sw["backend"])
    except ValueError as e:
        raise SpecError(source, "sweep.backend", repr(sw["backend"]),
                        f"a backend of plant {plant!r} ({e})") from None
    vs = variants.parse({"grid": values["grid"], "random": values["random"],
                         "samples": sw["samples"], "seed": sw["seed"]}, plant, source)
    n = registry.get(plant).n_joints
    pid_gains = F.pid_gains(values["pid"], n, source, base_dir)
    mpc = F.mpc_gains(values["mpc"], n, source, base_dir)
    loop = F.merge_modes(F.loop_overrides(values["loop"]), [pid_gains, mpc], source)
    spec = SweepSpec(sw["name"], plant, sw["backend"], sw["task"], float(sw["duration"]),
                     tuple(sw["controllers"]), vs, pid_gains, mpc, loop, int(sw["chunk_size"]),
                     bool(sw["stream"]), text, base_dir)
    for controller in spec.controllers:  # LoopConfig's own checks, before compiling
        try:
            loop_config(spec, controller)
        except ValueError as e:
            raise SpecError(source, "loop", repr(loop), f"valid loop settings ({e})") from None
    return spec


def loop_config(spec: SweepSpec, controller: str, static: dict | None = None,
                **changes) -> ro.LoopConfig:
    """The LoopConfig of `controller` in one static group (`static`: values of the
    static axes) of `spec`, with optional LoopConfig changes."""
    static = dict(static or {})
    rate = float(static.pop("servo_rate_hz", 500.0))
    return ro.LoopConfig(plant=spec.plant, task=spec.task, controller=controller,
                         duration=spec.duration, Ts=1.0 / rate, backend=spec.backend,
                         **{"sensor_noise": spec.variants.has_noise, **spec.loop, **static,
                            **changes})


def base_scenario(spec: SweepSpec, cfg: ro.LoopConfig) -> ro.Scenario:
    """The nominal Scenario every variant of `spec` starts from (gains, H_p, lambda)."""
    dtype = jnp.result_type(float)
    gains = None if spec.pid is None else spec.pid.pid_gains(dtype)
    mpc = spec.mpc.mpc if spec.mpc is not None else {}
    return ro.default_scenario(cfg, gains=gains, Hp=mpc.get("Hp"), lam=mpc.get("lam"),
                               seed=spec.seed)


def build_scenario(spec: SweepSpec, cfg: ro.LoopConfig, base: ro.Scenario,
                   values: dict) -> ro.Scenario:
    """The Scenario of one variant (traced values; used inside vmap)."""
    variants.check_sensor_noise(spec.variants, cfg.sensor_noise, base)
    return variants.apply(spec.plant, base, values, spec.seed)


def variant_table(spec: SweepSpec) -> dict:
    """Every variant's axis values, {axis: (V,) array} (see `VariantSpec.rows`)."""
    return spec.variants.table()


def describe_gains(spec: SweepSpec) -> str:
    """Which gains each controller runs with, for summaries and plots."""
    parts = []
    if "pid" in spec.controllers:
        if spec.pid is None:
            parts.append("PID: untuned STARTING_GAINS")
        else:
            file = spec.pid.metadata.get("gains_file")
            parts.append("PID: " + (Path(file).name if file else "inline gains from the spec"))
    if "mpc" in spec.controllers:
        mpc = dict(spec.mpc.mpc) if spec.mpc is not None else {}
        swept = "Hp" in spec.grid or "Hp" in spec.random
        if swept:
            mpc.pop("Hp", None)
            mpc.pop("Hp_real", None)
        text = ", ".join(f"{k}={v}" for k, v in mpc.items())
        file = spec.mpc.metadata.get("gains_file") if spec.mpc is not None else None
        parts.append("MPC: " + ("H_p swept" if swept else "") + (", " if swept and text else "")
                     + (text or ("" if swept else "the paper's H_p, lambda = 0"))
                     + (f" ({Path(file).name})" if file else ""))
    return "; ".join(parts)


__all__ = ["STATIC_AXES", "SweepSpec", "base_scenario", "build_scenario", "describe_gains",
           "load_spec", "loop_config", "parameter_names", "parse_spec", "plant_of", "schema",
           "variant_table"]
