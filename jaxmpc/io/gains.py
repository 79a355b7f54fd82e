"""Gains files: the one reader and the one writer, modes included.

A gains file holds what a tuned controller needs to run as it was tuned:

    [pid]       kp, ki, kd, tau_f, kb: a number or one per joint (>= 0);
                derivative, anti_windup: the modes the gains were tuned with
    [mpc]       Hp (the integer used), Hp_real, lam, Hc, reference, disturbance
                (each optional; present when the MPC was tuned)
    [metadata]  free: the criterion, loss, constraints met (rho, min tension),
                budget, versions

Every command that reads gains (`sweep`'s `[pid] gains_file`, `tune`'s starting
point, `reproduce`, `stability`) calls `read_gains`, so the modes always travel with
the gains: a PID tuned with derivative on error is never run with derivative on
measurement by accident.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from jaxmpc import control, pid
from jaxmpc.io.schema import REQUIRED, Choice, Either, ListOf, Number, SpecError, Table, validate
from jaxmpc.io.toml import dump_toml, read_toml

GAIN_FIELDS = ("kp", "ki", "kd", "tau_f", "kb")
MODE_FIELDS = ("derivative", "anti_windup")
MPC_FIELDS = ("Hp", "Hp_real", "lam", "Hc", "reference", "disturbance")


@dataclass(frozen=True)
class Gains:
    """A controller's tuned settings.

    Attributes:
      pid: {kp, ki, kd, tau_f, kb: (n,) float64 arrays} or None.
      derivative, anti_windup: the PID's modes (None: not fixed by these gains).
      mpc: {Hp, Hp_real, lam, Hc, reference, disturbance} (present keys only).
      metadata: free-form provenance (criterion, loss, rho, budget, ...).
    """

    pid: dict[str, np.ndarray] | None = None
    derivative: str | None = None
    anti_windup: str | None = None
    mpc: dict[str, Any] = field(default_factory=dict)
    metadata: dict[str, Any] = field(default_factory=dict)

    def pid_gains(self, dtype=None) -> pid.PIDGains:
        """The PID gains as a `PIDGains` of (n,) arrays."""
        import jax.numpy as jnp

        dtype = dtype or jnp.result_type(float)
        return pid.PIDGains(**{k: jnp.asarray(self.pid[k], dtype) for k in GAIN_FIELDS})

    @property
    def loop_modes(self) -> dict[str, Any]:
        """The LoopConfig fields these gains fix (PID modes; MPC Hc, reference,
        disturbance)."""
        modes = {}
        modes.update({k: getattr(self, k) for k in MODE_FIELDS if getattr(self, k) is not None})
        modes.update({k: self.mpc[k] for k in ("Hc", "reference", "disturbance") if k in self.mpc})
        return modes

    def replace(self, **changes) -> "Gains":
        return replace(self, **changes)


def _gain(default=REQUIRED) -> Either:
    """A gain: a number >= 0, or a list of them (one per joint)."""
    non_negative = Number(0.0, None)
    return Either((non_negative, ListOf(non_negative)), default=default)


class _Free:
    """Accepts any TOML value (the metadata table is free-form)."""

    default = None

    def check(self, value, path, source):
        return value

    def describe(self):
        return "any value"


SCHEMA = Table({
    "pid": Table({
        **{k: _gain() for k in ("kp", "ki", "kd")},
        "tau_f": _gain(default=0.0),
        "kb": _gain(default=0.0),
        "derivative": Choice(pid.DERIVATIVE_MODES, default=None),
        "anti_windup": Choice(pid.ANTI_WINDUP_MODES, default=None),
    }, default=None),
    "mpc": Table({
        "Hp": Number(1.0, 10_000.0, default=None),
        "Hp_real": Number(1.0, 10_000.0, default=None),
        "lam": Number(0.0, None, default=None),
        "Hc": Number(1, 4096, integer=True, default=None),
        "reference": Choice(control.REFERENCE_MODES, default=None),
        "disturbance": Choice(control.DISTURBANCE_MODES, default=None),
    }, default=None),
    "metadata": Table(keys=lambda k: None, values=_Free(), default=None),
})


def _known(tree: dict) -> dict:
    """`tree` without the tables, and the [pid]/[mpc] keys, that SCHEMA does not know."""
    out = {}
    for name, table in SCHEMA.fields.items():
        if name in tree:
            value = tree[name]
            if isinstance(value, dict) and table.keys is None:
                value = {k: v for k, v in value.items() if k in table.fields}
            out[name] = value
    return out


def read_gains(path: str | Path, n_joints: int | None = None,
               ignore_unknown: bool = False) -> Gains:
    """Reads and validates a gains file.

    Args:
      path: the TOML file.
      n_joints: broadcast scalar gains to this many joints and refuse lists of
        another length (None: the longest list's length).
      ignore_unknown: leave out unknown tables and keys instead of refusing them
        (files written by other tools); every known field is still checked.
    Raises:
      SpecError (a ValueError): naming the file and the field, for an unknown key,
        a negative or non-finite gain, a list of the wrong length or a bad mode.
    """
    path = Path(path)
    tree, _ = read_toml(path)
    if ignore_unknown:
        tree = _known(tree)
    return parse_gains(tree, path.name, n_joints)


def parse_gains(tree: dict, source: str, n_joints: int | None = None) -> Gains:
    """The Gains of a parsed gains-file tree (see `read_gains`)."""
    values = validate(tree, SCHEMA, source)
    if values["pid"] is None and values["mpc"] is None:
        raise SpecError(source, "pid", "nothing (no [pid] or [mpc] table)",
                        "a [pid] table with kp, ki, kd, or an [mpc] table")
    gains = None
    modes = {}
    if values["pid"] is not None:
        table = values["pid"]
        arrays = {k: np.atleast_1d(np.asarray(table[k], np.float64)) for k in GAIN_FIELDS}
        n = n_joints or max(len(a) for a in arrays.values())
        for k, a in arrays.items():
            if len(a) not in (1, n):
                raise SpecError(source, f"pid.{k}", f"{len(a)} values",
                                f"a number or {n} numbers (one per joint)")
        gains = {k: np.broadcast_to(a, (n,)).copy() for k, a in arrays.items()}
        modes = {k: table[k] for k in MODE_FIELDS}
    mpc = {k: v for k, v in (values["mpc"] or {}).items() if v is not None}
    return Gains(gains, **modes, mpc=mpc, metadata=dict(values["metadata"] or {}))


def write_gains(path: str | Path, gains: Gains, header: str = "") -> Path:
    """Writes `gains` as TOML (the format `read_gains` reads); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tables: dict[str, dict] = {}
    if gains.pid is not None:
        # The modes travel with the gains (None values are left out).
        tables["pid"] = {**{k: np.asarray(gains.pid[k], np.float64) for k in GAIN_FIELDS},
                         "derivative": gains.derivative, "anti_windup": gains.anti_windup}
    if gains.mpc:
        tables["mpc"] = {k: gains.mpc[k] for k in MPC_FIELDS if k in gains.mpc}
    if gains.metadata:
        tables["metadata"] = gains.metadata
    path.write_text(dump_toml(tables, header))
    return path


__all__ = ["GAIN_FIELDS", "Gains", "SCHEMA", "parse_gains", "read_gains", "write_gains"]
