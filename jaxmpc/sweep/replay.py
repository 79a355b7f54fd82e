"""Replaying rows of a finished sweep, with traces (`jaxmpc replay`).

A results folder's `meta.json` holds the spec's text, its folder, a copy of every
gains file it read, the chunk size, the dtype (`x64`) and the devices. A replay
rebuilds the spec from it, finds the job (controller, static group, chunk) that
computed the row, and runs that job again through `dispatch_job`, the function the
sweep itself calls: the same `jit(vmap(rollout))` shape (the whole chunk, padded as the
sweep padded it, sharded the same way), with `traces=True` (on an accelerator the sweep
ran that very program, `runs_traced`). Only the replayed lane leaves the device. The
replayed metrics are then compared with the stored row bit for bit.

Why the whole chunk: XLA may compile a batch of 1 differently from a batch of C (an
unbatched rollout, or a vmap of another size, can differ from the sweep in the last
ulp), so only the sweep's own shape is exact by construction. Per-step traces are
extra outputs of the scan and leave the metrics' arithmetic unchanged (tested in
`tests/test_replay.py`). The price is a chunk's worth of traces in memory
(`trace_bytes`); a replay refuses one larger than `max_trace_bytes`.

A replay on a different dtype is refused (the numbers would be other numbers); on
other devices or other jax versions it warns, and the comparison says how far the
metrics moved.
"""

from __future__ import annotations

import dataclasses
import json
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import jax
import numpy as np

from jaxmpc import rollout as ro
from jaxmpc.io.results import MARKER, load_table, machine_metadata
from jaxmpc.io.toml import parse_toml
from jaxmpc.sweep.run import (MAX_TRACE_BYTES, METRIC_COLUMNS, Job, compile_runners,
                              dispatch_job, metric_columns, plan, program_of, trace_bytes,
                              variant_sharding)
from jaxmpc.sweep.spec import SweepSpec, loop_config, parse_spec

LOWER_IS_WORSE = ("min_tension",)
"""Metrics whose smallest value is the worst (every other metric: its largest)."""
FLAG_RANK = {"diverged": "rms_error", "slack_cable": "min_tension",
             "fk_not_converged": "max_fk_residual"}
"""The metric that ranks the rows of each flagged status, worst first."""


class ReplayMismatch(ValueError):
    """A replay on the sweep's own machine and dtype did not give the stored metrics."""


def warn(message: str) -> None:
    warnings.warn(message, stacklevel=3)


# ------------------------------------------------------------------ the folder


def load_meta(folder: str | Path) -> dict:
    """A sweep's meta.json.

    Raises:
      FileNotFoundError, or ValueError when it is not a sweep's (no spec inside).
    """
    path = Path(folder) / "meta.json"
    meta = json.loads(path.read_text())
    if not isinstance(meta, dict) or meta.get("written_by") != MARKER or "spec" not in meta:
        raise ValueError(f"{path}: not the meta.json of a jaxmpc sweep (no spec in it)")
    return meta


def check_machine(meta: dict, folder: Path, say: Callable[[str], None] = warn) -> bool:
    """True when this process matches the sweep's devices and jax versions.

    Raises:
      ValueError: when the sweep ran in another dtype (x64 on or off).
    """
    here = machine_metadata()
    if "x64" in meta and bool(meta["x64"]) != here["x64"]:
        raise ValueError(
            f"{folder}: the sweep ran with x64 = {meta['x64']} and this process has x64 = "
            f"{here['x64']}; a replay must use the sweep's dtype "
            f"(set JAX_ENABLE_X64={int(bool(meta['x64']))})")
    same = True
    for key, what in (("devices", "devices"), ("versions", "package versions")):
        if key in meta and meta[key] != here[key]:
            say(f"replay: {folder} was swept on other {what} ({meta[key]}; here {here[key]}): "
                "the metrics may differ in the last digits")
            same = False
    return same


def spec_of(meta: dict, folder: Path, say: Callable[[str], None] = warn) -> SweepSpec:
    """The sweep's spec, rebuilt from meta.json, with the gains it ran (the copies of
    its gains files in meta.json, even when the files changed or moved since)."""
    text = meta["spec"]
    source = f"{folder / 'meta.json'} (spec)"
    tree = parse_toml(text, source)
    base = Path(meta["spec_dir"]) if meta.get("spec_dir") else None
    with tempfile.TemporaryDirectory() as tmp:
        for table, stored in (meta.get("gains_files") or {}).items():
            section = tree.get(table)
            if not isinstance(section, dict) or "gains_file" not in section:
                continue
            original = Path(stored["path"])
            if not original.is_file() or original.read_text() != stored["text"]:
                say(f"replay: {original} changed or is gone since the sweep; replaying with "
                    "its copy in meta.json")
            copy = Path(tmp) / table / original.name
            copy.parent.mkdir()
            copy.write_text(stored["text"])
            section["gains_file"] = str(copy)
        spec = parse_spec(tree, text, base_dir=base, source=source)
    # The command line may have overridden the spec's chunk size and backend.
    return dataclasses.replace(spec, chunk_size=int(meta["chunk_size"]),
                               backend=meta.get("backend", spec.backend))


# ------------------------------------------------------------------ selecting rows


def query(df, where: str):
    """The rows of `df` where the pandas query `where` holds (column names with dots
    in backticks: "`payload.mass` > 0.2 and status == 'slack_cable'")."""
    try:
        return df.query(where)
    except Exception as e:  # pandas raises many kinds; one shape for the CLI
        raise ValueError(f"--where {where!r}: not a valid query on the results table "
                         f"({type(e).__name__}: {e})") from None


def worst_rows(df, metric: str, k: int = 1, where: str | None = None) -> list[int]:
    """The row numbers of the `k` worst rows by `metric` (largest, or smallest for
    LOWER_IS_WORSE), among the rows where `where` holds."""
    numeric = [c for c in METRIC_COLUMNS if c not in ("status", "diverged")]
    if metric not in numeric:
        raise ValueError(f"--worst: got {metric!r}; expected one of {', '.join(numeric)}")
    rows = df if where is None else query(df, where)
    order = rows[metric].sort_values(ascending=metric in LOWER_IS_WORSE, kind="stable")
    return [int(i) for i in order.index[:k]]


def flagged_rows(df, k: int) -> dict[str, list[int]]:
    """{flagged status: its k worst row numbers (ranked by FLAG_RANK)}."""
    return {flag: worst_rows(df[df["status"] == flag], metric, k)
            for flag, metric in FLAG_RANK.items()}


def select_rows(df, rows: Sequence[int] | None = None, worst: str | None = None,
                k: int = 1, where: str | None = None) -> list[int]:
    """Row numbers from `--row`, or `--worst` / `--where` (`k` rows at most).

    Raises:
      ValueError: no selection, both kinds, a row out of range, or no row matching.
    """
    if k < 1:
        raise ValueError(f"--k: got {k}; expected an integer >= 1")
    if rows and (worst or where):
        raise ValueError("--row: give either --row or --worst/--where, not both")
    if rows:
        for r in rows:
            if not 0 <= r < len(df):
                raise ValueError(f"--row: got {r}; expected a row number in [0, {len(df) - 1}]")
        return list(rows)
    if worst:
        picked = worst_rows(df, worst, k, where)
    elif where:
        picked = [int(i) for i in query(df, where).index[:k]]
    else:
        raise ValueError("replay: give --row N, --worst METRIC or --where EXPR")
    if not picked:
        raise ValueError(f"replay: no row matches --where {where!r}")
    return picked


# ------------------------------------------------------------------ replaying


@dataclass
class Replay:
    """One replayed row.

    Attributes:
      row: its row number in results.parquet (-1 for an overlay the sweep did not run).
      variant: {"row", "variant", "controller", every axis: value}.
      cfg: the LoopConfig it ran with (traces on).
      metrics: its Metrics, numpy, with Traces.
      replayed, stored: its metric columns, replayed and as stored (None: not stored).
      mismatches: the columns whose replayed value differs from the stored one.
      overlay: the other controller on the same variant (when asked for).
    """

    row: int
    variant: dict
    cfg: ro.LoopConfig
    metrics: ro.Metrics
    replayed: dict
    stored: dict | None
    mismatches: tuple[str, ...]
    overlay: "Replay | None" = None

    @property
    def exact(self) -> bool | None:
        """True when every metric equals the stored one bit for bit (None: none stored)."""
        return None if self.stored is None else not self.mismatches

    def verdict(self) -> str:
        """One line: whether the replay reproduced the stored row."""
        if self.stored is None:
            return "not in the sweep (no stored metrics to compare)"
        if not self.mismatches:
            return "replayed metrics equal the stored row bit for bit"
        return "DIFFERS from the stored row: " + ", ".join(
            f"{c} {self.stored[c]!r} -> {self.replayed[c]!r}" for c in self.mismatches)


def same_bits(a, b) -> bool:
    """Equal values, floats compared by their float64 bits."""
    if isinstance(a, str) or isinstance(b, str):
        return a == b
    if isinstance(a, (bool, np.bool_)) or isinstance(b, (bool, np.bool_)):
        return bool(a) == bool(b)
    return np.float64(a).tobytes() == np.float64(b).tobytes()


def plain(value):
    """A numpy scalar as a Python one (for the variant dict)."""
    return value.item() if isinstance(value, np.generic) else value


class Replayer:
    """Replays rows of one results folder; the compiled runners and the last chunk
    run are kept, so consecutive rows of one chunk cost one run."""

    def __init__(self, folder: str | Path, say: Callable[[str], None] = warn,
                 max_trace_bytes: int = MAX_TRACE_BYTES, programs: dict | None = None):
        self.folder = Path(folder)
        self.meta = load_meta(self.folder)
        self.same_machine = check_machine(self.meta, self.folder, say)
        self.spec = spec_of(self.meta, self.folder, say)
        self.chunk = self.spec.chunk_size
        self.table = load_table(self.folder).reset_index(drop=True)
        self.max_trace_bytes = max_trace_bytes
        self.jobs = list(plan(self.spec, self.chunk))
        # {program: (runner, cfg)}; `programs`: the sweep's own traced programs
        # (SweepResult.replay_programs).
        self._runners: dict = dict(programs or {})
        self._last: tuple = (None, None)  # the last chunk run (one chunk of traces is kept)

    def job_of(self, controller: str, variant: int) -> Job:
        """The job that computed (or would compute) `variant` under `controller`."""
        other = None
        for job in self.jobs:
            if variant in job.rows:
                if job.controller == controller:
                    return job
                other = job
        if other is None:
            raise ValueError(f"replay: variant {variant} is not in the sweep's plan")
        return dataclasses.replace(other, index=-1, controller=controller, file="")

    def _check_trace_memory(self, job: Job) -> None:
        cfg = loop_config(self.spec, job.controller, job.static, traces=True)
        if trace_bytes(self.chunk, cfg) > self.max_trace_bytes:
            raise ValueError(
                f"replay: the traces of a chunk of {self.chunk} variants take "
                f"{trace_bytes(self.chunk, cfg) / 2**30:.3g} GiB, over max_trace_bytes = "
                f"{self.max_trace_bytes / 2**30:.3g} GiB; the exact replay runs the "
                "sweep's whole chunk: replay on a machine with the memory, or raise the limit")

    def prepare(self, rows) -> None:
        """Compiles, side by side, every program that replaying `rows` will need."""
        df = self.table
        self.prepare_jobs([self.job_of(str(df.at[int(r), "controller"]),
                                       int(df.at[int(r), "variant"])) for r in rows])

    def prepare_jobs(self, jobs: list[Job]) -> None:
        """Compiles the programs of `jobs` not compiled yet, through the sweep's own
        `compile_runners` (so a replay runs what the sweep ran)."""
        jobs = [j for j in jobs if program_of(j) not in self._runners]
        for job in jobs:
            self._check_trace_memory(job)
        self._runners.update(compile_runners(self.spec, jobs, self.chunk, variant_sharding(),
                                             traces=True))

    def run(self, job: Job) -> tuple[ro.Metrics, ro.LoopConfig]:
        """`job` through the sweep's function shape, traces on (cached): its Metrics as
        device arrays of the whole padded chunk, and its LoopConfig."""
        key = program_of(job)
        if key not in self._runners:
            self.prepare_jobs([job])
        runner, cfg = self._runners[key]
        run_key = (job.controller, job.rows.start)
        if self._last[0] != run_key:
            self._last = (None, None)
            # Kept on the device: a replay fetches only its own lane (a chunk's traces are
            # gigabytes on a GPU sweep's chunk sizes).
            self._last = (run_key, dispatch_job(runner, self.spec, job, self.chunk,
                                                variant_sharding()))
        return self._last[1], cfg

    def variant_of(self, row: int, controller: str, variant: int) -> dict:
        values = self.spec.variants.rows(np.array([variant]))
        axes = list(self.spec.grid) + list(self.spec.random)
        return {"row": row, "variant": variant, "controller": controller,
                **{a: plain(values[a][0]) for a in axes}}

    def replay_variant(self, controller: str, variant: int, row: int | None = None) -> Replay:
        """The replay of `variant` under `controller`; compared with its stored row when
        the sweep has one (`row`: its row number, found when None)."""
        df = self.table
        if row is None:
            hit = df.index[(df["controller"] == controller) & (df["variant"] == variant)]
            row = int(hit[0]) if len(hit) else -1
        job = self.job_of(controller, variant)
        batch, cfg = self.run(job)
        i = variant - job.rows.start
        lane = jax.tree_util.tree_map(lambda x: np.array(x[i:i + 1]), batch)  # one lane, a copy
        replayed = {c: plain(v[0]) for c, v in metric_columns(lane, cfg).items()}
        stored = None if row < 0 else {c: plain(df.at[row, c]) for c in METRIC_COLUMNS}
        mismatches = () if stored is None else tuple(
            c for c in METRIC_COLUMNS if not same_bits(stored[c], replayed[c]))
        metrics = jax.tree_util.tree_map(lambda x: x[0], lane)
        return Replay(row, self.variant_of(row, controller, variant), cfg, metrics, replayed,
                      stored, mismatches)

    def replay(self, row: int, overlay: bool = False) -> Replay:
        """Row `row` of results.parquet, with the other controller overlaid if asked."""
        if not 0 <= row < len(self.table):
            raise ValueError(f"--row: got {row}; expected a row number in "
                             f"[0, {len(self.table) - 1}]")
        controller, variant = self.table.at[row, "controller"], int(self.table.at[row, "variant"])
        out = self.replay_variant(controller, variant, row)
        if overlay:
            other = next(c for c in ro.CONTROLLERS if c != controller)
            out.overlay = self.replay_variant(other, variant)
        return out


def replay(folder: str | Path, row: int, *, overlay: bool = False,
           strict: bool = True) -> tuple[ro.Metrics, dict]:
    """Replays row `row` of a results folder with traces.

    Returns:
      (its Metrics with Traces (numpy), its variant: row, variant, controller and
      every axis value).
    Raises:
      ReplayMismatch: when `strict` and the replay, on the sweep's own devices and
        versions, does not give the stored metrics bit for bit.
    """
    replayer = Replayer(folder)
    r = replayer.replay(row, overlay=overlay)
    if strict and replayer.same_machine and r.mismatches:
        raise ReplayMismatch(f"{folder}: row {row}: {r.verdict()}")
    return r.metrics, r.variant


__all__ = ["FLAG_RANK", "LOWER_IS_WORSE", "MAX_TRACE_BYTES", "Replay", "ReplayMismatch",
           "Replayer", "check_machine", "flagged_rows", "load_meta", "query", "replay",
           "same_bits", "select_rows", "spec_of", "worst_rows"]
