"""`jaxmpc report RESULTS`: the summary table, plots and one-page report of a sweep.

The table gives, per controller, the status counts and the medians of the metrics
over the variants whose status is "ok": a diverged, slack-cable or FK-failed variant
is counted, never averaged in. The figures are `jaxmpc.plots.sweep`'s. Both say
which gains each controller ran with (from the folder's meta.json).

`report.html` (static: no server, no JavaScript) holds the summary table, every
plot, the k worst rows of each flag (diverged, slack_cable, fk_not_converged) with
their replay figures (`jaxmpc.sweep.replay`, each checked against the stored row),
and the spec and metadata (commit, versions, devices, wall time).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from jaxmpc.io.results import load_table as load
from jaxmpc.plots import html
from jaxmpc.plots.sweep import METRICS, plots

COUNTS = (("ok", "ok"), ("diverged", "diverged"), ("slack", "slack_cable"),
          ("fk_fail", "fk_not_converged"))
MEDIANS_NOTE = ("(medians over the ok variants only: diverged, slack_cable and fk_not_converged "
                "variants are counted and excluded; errors in rad or rad/s by task)")


def read_meta(folder: str | Path) -> dict:
    """A results folder's meta.json ({} if unreadable)."""
    try:
        meta = json.loads((Path(folder) / "meta.json").read_text())
        return meta if isinstance(meta, dict) else {}
    except (OSError, ValueError):
        return {}


def usable(df):
    """The rows whose status is "ok" (not diverged, no slack cable, FK converged)."""
    return df[df["status"] == "ok"]


def gains_used(folder: str | Path) -> str:
    """Which gains the controllers of a results folder ran with ('' if unknown)."""
    return read_meta(folder).get("gains", "")


def summary_rows(df) -> list[dict]:
    """Per controller: variants, status counts, and the medians of METRICS (status ok)."""
    rows = []
    for ctrl, g in df.groupby("controller", sort=True):
        counts = g["status"].value_counts()
        good = usable(g)
        row = {"controller": ctrl, "variants": len(g)}
        row.update({name: int(counts.get(status, 0)) for name, status in COUNTS})
        row.update({m: float(np.median(good[m])) if len(good) else float("nan") for m in METRICS})
        rows.append(row)
    return rows


def summary(df, gains: str = "") -> str:
    """A text table: per controller, the status counts and the medians of the
    metrics over the variants whose status is ok."""
    widths = {"controller": -10, "variants": 8, "ok": 7, "diverged": 8, "slack": 6, "fk_fail": 7}
    lines = [" ".join(f"{k:<{-w}}" if w < 0 else f"{k:>{w}}" for k, w in widths.items())
             + "".join(f" {m:>13}" for m in METRICS)]
    for row in summary_rows(df):
        lines.append(" ".join(f"{row[k]:<{-w}}" if w < 0 else f"{row[k]:>{w}}"
                              for k, w in widths.items())
                     + "".join(f" {row[m]:>13.4g}" for m in METRICS))
    lines.append(MEDIANS_NOTE)
    if gains:
        lines.append(f"gains: {gains}")
    return "\n".join(lines)


def replay_flagged(folder: Path, k: int, out_dir: Path,
                   programs: dict | None = None) -> tuple[dict, list[str]]:
    """Replays the k worst rows of each flag; ({flag: [(Replay, figure path)]}, notes).
    `programs`: see `Replayer`."""
    from jaxmpc.plots.replay import replay_figure
    from jaxmpc.sweep.replay import Replayer, flagged_rows

    notes: list[str] = []
    try:
        replayer = Replayer(folder, say=notes.append, programs=programs)
        flagged = flagged_rows(replayer.table, k)
        done = {}
        rows_to_replay = sorted({r for rows in flagged.values() for r in rows})
        replayer.prepare(rows_to_replay)  # their programs compile side by side
        # In table order, so the rows of one chunk share one run.
        for row in rows_to_replay:
            r = replayer.replay(row)
            done[row] = (r, replay_figure(r, out_dir / f"row_{row}.png"))
    except (ValueError, OSError) as e:
        return {}, notes + [f"no replays: {e}"]
    return {flag: [done[r] for r in rows] for flag, rows in flagged.items()}, notes


def _flag_section(flag: str, replays: list, page_dir: Path) -> str:
    from jaxmpc.sweep.replay import FLAG_RANK

    if not replays:
        return html.paragraph(f"No row has status {flag}.")
    parts = [html.paragraph(f"The {len(replays)} worst by {FLAG_RANK[flag]}; each replayed "
                            "with traces through the sweep's own compiled chunk.")]
    for r, fig in replays:
        parts.append(f"<h3>row {r.row}</h3>")
        parts.append(html.table([{**r.variant, **{m: r.stored[m] for m in METRICS}}]))
        parts.append(html.paragraph(r.verdict(), "good" if r.exact else "bad"))
        parts.append(html.image(fig, page_dir, f"replay of row {r.row}"))
    return "\n".join(parts)


def metadata_rows(meta: dict) -> list[dict]:
    """The metadata the report shows, as (field, value) rows."""
    versions = meta.get("versions") or {}
    wall = meta.get("wall_time_s")
    fields = {
        "name": meta.get("name"), "commit": meta.get("git_commit"),
        "jax": versions.get("jax"), "jaxlib": versions.get("jaxlib"),
        "devices": ", ".join(meta.get("devices") or []), "x64": meta.get("x64"),
        "platform": meta.get("platform"),
        "wall time": f"{wall:.1f} s" if isinstance(wall, (int, float)) else "unknown",
        "variants": meta.get("n_variants"), "controllers": ", ".join(meta.get("controllers") or []),
        "chunk size": meta.get("chunk_size"), "gains": meta.get("gains"),
        "spec folder": meta.get("spec_dir"),
    }
    return [{"field": k, "value": "" if v is None else str(v)} for k, v in fields.items()]


def html_report(base: Path, df, pngs: list[Path], flagged: dict, notes: list[str]) -> Path:
    """Writes base/report.html; returns its path."""
    meta = read_meta(base)
    page = base / "report.html"
    summary_html = (html.table(summary_rows(df)) + html.paragraph(MEDIANS_NOTE)
                    + html.paragraph(f"gains: {meta.get('gains', 'unknown')}"))
    sections = [("Summary", summary_html),
                ("Plots", "\n".join(html.image(p, base, css="plot") for p in pngs) or html.paragraph("none"))]
    from jaxmpc.sweep.replay import FLAG_RANK

    for flag in FLAG_RANK:
        sections.append((f"Worst rows: {flag}", _flag_section(flag, flagged.get(flag, []), base)))
    if notes:
        sections.append(("Replay notes", "\n".join(html.paragraph(n, "bad") for n in notes)))
    sections.append(("Metadata", html.table(metadata_rows(meta))))
    sections.append(("Spec", html.preformatted(meta.get("spec", "(not recorded)"))))
    page.write_text(html.page(f"jaxmpc sweep report: {meta.get('name', base.name)}", sections))
    return page


def report(results: str | Path, out_dir: str | Path | None = None, k: int = 3,
           replays: bool = True, programs: dict | None = None) -> tuple[str, list[Path]]:
    """Summary text, plots (beside the table, or in `out_dir`), the replays of the `k`
    worst rows of each flag (RESULTS/replays/) and RESULTS/report.html; returns the
    text and every file written. `programs`: the traced programs the sweep ran
    (SweepResult.replay_programs), which the replays reuse instead of compiling."""
    df = load(results)
    base = Path(results) if Path(results).is_dir() else Path(results).parent
    gains = gains_used(base)
    pngs = plots(df, out_dir or base / "plots", gains)
    flagged, notes = replay_flagged(base, k, base / "replays", programs) if replays else ({}, [])
    figures = [fig for rows in flagged.values() for _, fig in rows]
    page = html_report(base, df, pngs, flagged, notes)
    return summary(df, gains), pngs + list(dict.fromkeys(figures)) + [page]


__all__ = ["METRICS", "gains_used", "html_report", "load", "metadata_rows", "plots", "read_meta",
           "replay_flagged", "report", "summary", "summary_rows", "usable"]
