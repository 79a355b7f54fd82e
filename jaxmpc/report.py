"""`jaxmpc report RESULTS`: the summary table and plots of a sweep's results folder.

The table gives, per controller, the status counts and the medians of the metrics
over the variants whose status is "ok": a diverged, slack-cable or FK-failed variant
is counted, never averaged in. The figures are `jaxmpc.plots.sweep`'s. Both say
which gains each controller ran with (from the folder's meta.json).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from jaxmpc.plots.sweep import METRICS, plots


def load(results: str | Path):
    """The results table as a pandas DataFrame (a folder or a .parquet file)."""
    import pandas as pd

    path = Path(results)
    if path.is_dir():
        path = path / "results.parquet"
    if not path.exists():
        raise FileNotFoundError(f"{path}: no results table (did the sweep finish?)")
    return pd.read_parquet(path)


def gains_used(folder: str | Path) -> str:
    """Which gains the controllers of a results folder ran with ('' if unknown)."""
    try:
        return json.loads((Path(folder) / "meta.json").read_text()).get("gains", "")
    except (OSError, ValueError):
        return ""


def summary(df, gains: str = "") -> str:
    """A text table: per controller, the status counts and the medians of the
    metrics over the variants whose status is ok."""
    lines = []
    header = f"{'controller':<10} {'variants':>8} {'ok':>7} {'diverged':>8} {'slack':>6} {'fk_fail':>7}"
    header += "".join(f" {m:>13}" for m in METRICS)
    lines.append(header)
    for ctrl, g in df.groupby("controller", sort=True):
        counts = g["status"].value_counts()
        good = g[g["status"] == "ok"]
        row = (f"{ctrl:<10} {len(g):>8} {counts.get('ok', 0):>7} {counts.get('diverged', 0):>8} "
               f"{counts.get('slack_cable', 0):>6} {counts.get('fk_not_converged', 0):>7}")
        row += "".join(f" {np.median(good[m]) if len(good) else float('nan'):>13.4g}"
                       for m in METRICS)
        lines.append(row)
    lines.append("(medians over variants with status ok: flagged variants are counted, not "
                 "averaged in; errors in rad or rad/s by task)")
    if gains:
        lines.append(f"gains: {gains}")
    return "\n".join(lines)


def report(results: str | Path, out_dir: str | Path | None = None) -> tuple[str, list[Path]]:
    """Summary text and plots for a results folder (plots go beside the table)."""
    df = load(results)
    base = Path(results) if Path(results).is_dir() else Path(results).parent
    gains = gains_used(base)
    return summary(df, gains), plots(df, out_dir or base / "plots", gains)


__all__ = ["gains_used", "load", "report", "summary"]
