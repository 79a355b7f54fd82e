"""The reproduction's tables: the results table, Table I and the findings as
Markdown (`format_table`), the same rows as CSV, and JSON-safe summaries."""

from __future__ import annotations

import csv
import os
import platform
from pathlib import Path

import numpy as np

from jaxmpc.reproduce.findings import finite_or_none, summarize

COLUMNS = (("rms_error", "rms err"), ("max_error", "max err"), ("overshoot", "overshoot"),
            ("settling_time", "settling [s]"), ("rms_current", "rms current [A]"),
            ("rms_du", "rms du [A]"), ("min_tension", "min tension [N]"),
            ("diverged", "diverged"))


def fmt(v) -> str:
    """A table cell: yes/no, '-' for a missing or non-finite number, else 4 digits."""
    if isinstance(v, bool):
        return "yes" if v else "no"
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "-"
    return f"{v:.4g}"


def gains_text(g: dict) -> str:
    """The PID gains in words (one number when shared by every joint)."""
    def one(x):
        x = np.asarray(x)
        return f"{x[0]:.4g}" if np.allclose(x, x[0]) else "[" + ", ".join(f"{v:.3g}" for v in x) + "]"

    return f"kp={one(g['kp'])} ki={one(g['ki'])} kd={one(g['kd'])} tau_f={one(g['tau_f'])}"


def experiment_rows(results: list[dict]) -> list[dict]:
    """One table row per (experiment, controller), MPC first."""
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
                m = r["mpc_settings"]
                row["settings"] = (f"H_p={m['Hp']:g}, lambda={m['lam']:g}, H_c={m['Hc']}, "
                                   f"d={m['disturbance']}, predictor={s.predictor}, "
                                   f"reference={m['reference']}")
                row["gains_source"] = r["mpc_source"]
            else:
                row["settings"] = (gains_text(r["gains"]) + f", derivative on "
                                   f"{r['pid_modes']['derivative']}, anti-windup "
                                   f"{r['pid_modes']['anti_windup']}")
                row["gains_source"] = r["gains_source"]
            rows.append(row)
    return rows


def format_table(rows: list[dict], timing: list[dict], found: list[dict], meta: dict) -> str:
    """table.md: the results table, the settings, Table I and the findings."""
    lines = ["# Seed paper experiments, simulated (jaxmpc reproduce)", ""]
    lines.append(f"- command: `{meta['command']}`")
    lines.append(f"- machine: {meta['machine']}; jax {meta['jax']} ({meta['backend']}), "
                 f"dtype {meta['dtype']}; date {meta['date']}; wall time {meta['wall_s']:.0f} s")
    lines.append("- errors and overshoot: worst joint; rms current, rms du: mean over joints; "
                 "units rad (position) or rad/s (velocity)")
    lines.append("")
    head = ["experiment", "controller"] + [h for _, h in COLUMNS] + ["gains source"]
    lines.append("| " + " | ".join(head) + " |")
    lines.append("|" + "---|" * len(head))
    for r in rows:
        cells = [f"{r['figure']} {r['experiment']} [{r['unit']}]", r["controller"].upper()]
        cells += [fmt(r[k]) for k, _ in COLUMNS] + [r["gains_source"]]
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
                     f"{fmt(t['paper_us'])} |")
    lines.append("")
    lines.append("## Findings")
    lines.append("")
    for f in found:
        lines.append(f"- {f['finding']}: **{f['verdict']}**. {f['text']}.")
    return "\n".join(lines) + "\n"


def json_safe(x):
    """`x` with numpy values, paths and non-finite floats made JSON-safe."""
    if isinstance(x, dict):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return finite_or_none(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.ndarray):
        return json_safe(x.tolist())
    if isinstance(x, Path):
        return str(x)
    return x


def write_csv(path: Path, rows: list[dict]) -> None:
    """`rows` (dicts with the same keys) as CSV; None becomes an empty cell."""
    keys = list(rows[0])
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if v is None else v) for k, v in r.items()})


def machine() -> str:
    """The machine, in words (architecture, system, cores, Python)."""
    return f"{platform.machine()} {platform.system()}, {os.cpu_count()} CPU cores, " \
           f"python {platform.python_version()}"


__all__ = ["COLUMNS", "experiment_rows", "fmt", "format_table", "gains_text", "json_safe",
           "machine", "write_csv"]
