"""Field sets that several spec kinds share: the closed loop's settings, PID and MPC
gains (inline or from a gains file). Defined once here, used by every spec schema."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from jaxmpc import control, pid
from jaxmpc.io.gains import GAIN_FIELDS, Gains, read_gains
from jaxmpc.io.schema import (Choice, Either, Field, Flag, ListOf, Number, SpecError, Table,
                              Text)
from jaxmpc.rollout import CONTROLLERS, PLANTS, BACKENDS

LOOP_FIELDS: dict[str, Field] = {
    "quantize": Flag(default=None),
    "fk_iterations": Number(1, 50, integer=True, default=None),
    "error_bound": Number(0.0, None, lo_open=True, default=None),
    "settle_band": Number(0.0, None, lo_open=True, default=None),
    "hp_max": Number(1, 4096, integer=True, default=None),
    "predictor": Choice(("published", "eq20"), default=None),
    "derivative": Choice(pid.DERIVATIVE_MODES, default=None),
    "anti_windup": Choice(pid.ANTI_WINDUP_MODES, default=None),
    "Hc": Number(1, 4096, integer=True, default=None),
}
"""The `[loop]` table: LoopConfig fields a spec may set (absent: LoopConfig's default)."""

PLANT = Choice(PLANTS)
BACKEND = Choice(BACKENDS, default="jax")
TASK = Choice(control.TASKS)
CONTROLLER_LIST = ListOf(Choice(CONTROLLERS), unique=True, default=["mpc", "pid"])
PATH = Text(what="a file path")


def _gain(default=None) -> Either:
    non_negative = Number(0.0, None)
    return Either((non_negative, ListOf(non_negative)), default=default)


PID_FIELDS: dict[str, Field] = {
    "gains_file": Text(what="a path to a gains TOML (relative to the spec)", default=None),
    **{k: _gain() for k in GAIN_FIELDS},
    "derivative": Choice(pid.DERIVATIVE_MODES, default=None),
    "anti_windup": Choice(pid.ANTI_WINDUP_MODES, default=None),
}
"""The `[pid]` table: a gains file, or inline gains (kp, ki, kd required)."""

MPC_FIELDS: dict[str, Field] = {
    "gains_file": Text(what="a path to a gains TOML (relative to the spec)", default=None),
    "Hp": Number(1.0, 10_000.0, default=None),
    "lam": Number(0.0, None, default=None),
}
"""The `[mpc]` table: a tuned-MPC gains file, or H_p and lambda inline."""


def loop_overrides(values: dict | None) -> dict[str, Any]:
    """The `[loop]` settings that were given."""
    return {k: v for k, v in (values or {}).items() if v is not None}


def resolve_path(value: str, base_dir: Path | None) -> Path:
    path = Path(value)
    return path if path.is_absolute() or base_dir is None else base_dir / path


def _file_gains(values: dict, n: int, source: str, where: str, base_dir: Path | None) -> Gains:
    path = resolve_path(values["gains_file"], base_dir)
    if not path.exists():
        raise SpecError(source, f"{where}.gains_file", repr(values["gains_file"]),
                        f"an existing gains file (no such file: {path})")
    inline = [k for k, v in values.items() if k != "gains_file" and v is not None]
    if inline:
        raise SpecError(source, f"{where}.{inline[0]}", "a value beside gains_file",
                        "either gains_file or inline values, not both")
    try:
        gains = read_gains(path, n)
        return gains.replace(metadata={**gains.metadata, "gains_file": str(path)})
    except ValueError as e:
        raise SpecError(source, f"{where}.gains_file", repr(values["gains_file"]),
                        f"a valid gains file ({e})") from None


def pid_gains(values: dict | None, n: int, source: str, base_dir: Path | None,
              where: str = "pid") -> Gains | None:
    """The PID `Gains` of a validated `[pid]` table (from its file, modes included)."""
    if values is None:
        return None
    if values["gains_file"] is not None:
        gains = _file_gains(values, n, source, where, base_dir)
        if gains.pid is None:
            raise SpecError(source, f"{where}.gains_file", repr(values["gains_file"]),
                            "a gains file with a [pid] table")
        return gains
    arrays = {}
    for k in GAIN_FIELDS:
        v = values[k]
        if v is None and k in ("kp", "ki", "kd"):
            raise SpecError(source, f"{where}.{k}", "nothing (the key is missing)",
                            "a gain >= 0 or one per joint (or pid.gains_file)")
        a = np.atleast_1d(np.asarray(0.0 if v is None else v, np.float64))
        if len(a) not in (1, n):
            raise SpecError(source, f"{where}.{k}", f"{len(a)} values", f"a number or {n} numbers")
        arrays[k] = np.broadcast_to(a, (n,)).copy()
    return Gains(arrays, derivative=values["derivative"], anti_windup=values["anti_windup"])


def mpc_gains(values: dict | None, n: int, source: str, base_dir: Path | None,
              where: str = "mpc") -> Gains | None:
    """The MPC `Gains` of a validated `[mpc]` table (H_p, lambda and modes)."""
    if values is None:
        return None
    if values["gains_file"] is not None:
        return _file_gains(values, n, source, where, base_dir)
    return Gains(mpc={k: values[k] for k in ("Hp", "lam") if values[k] is not None})


def merge_modes(loop: dict, gains: list[Gains | None], source: str) -> dict:
    """`loop` with the modes the gains were tuned with; a conflicting `[loop]`
    setting is refused (the modes travel with the gains)."""
    out = dict(loop)
    for g in gains:
        if g is None:
            continue
        for key, value in g.loop_modes.items():
            if key in loop and loop[key] != value:
                raise SpecError(source, f"loop.{key}", repr(loop[key]),
                                f"{value!r}, the mode its gains were tuned with (or leave it out)")
            out[key] = value
    return out


LOOP_TABLE = Table(LOOP_FIELDS, default={})
PID_TABLE = Table(PID_FIELDS, default=None)
MPC_TABLE = Table(MPC_FIELDS, default=None)

__all__ = ["BACKEND", "CONTROLLER_LIST", "LOOP_FIELDS", "LOOP_TABLE", "MPC_FIELDS", "MPC_TABLE",
           "PID_FIELDS", "PID_TABLE", "PLANT", "TASK", "loop_overrides", "merge_modes",
           "mpc_gains", "pid_gains", "resolve_path"]
