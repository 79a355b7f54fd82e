"""The README's robot position fronts are the recorded run's.

`docs/figures/compare_robot_position_fronts.csv` holds the non-dominated points of the
run the README reports (`jaxmpc compare sweeps/compare_robot_position.toml`). The verdict
("the PID dominates both fronts at every RMS du") is recomputed from it with
`compare.dominance`, and every ratio and point the README's fronts paragraph prints is
recomputed and must appear, to the digits printed. No rollout is run.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from jaxmpc import compare

ROOT = Path(__file__).parents[1]
README = (ROOT / "README.md").read_text()
FRONTS = ROOT / "docs" / "figures" / "compare_robot_position_fronts.csv"
PARAGRAPH = README[README.index("**Pareto fronts**"):README.index("## Beyond the paper")]
PARAGRAPH = " ".join(PARAGRAPH.split())  # line breaks as spaces


def _front(kind: str, family: str) -> tuple[np.ndarray, np.ndarray]:
    """(RMS du [A], RMS error [rad]) of one family's non-dominated points, by du."""
    rows = [r for r in csv.DictReader(open(FRONTS))
            if r["front"] == kind and r["family"] == family]
    pts = sorted((float(r["rms_du_A"]), float(r["rms_error"])) for r in rows)
    return np.array([p[0] for p in pts]), np.array([p[1] for p in pts])


def _ratios(kind: str) -> np.ndarray:
    """At each MPC front point: its error over the best PID error with at most its du."""
    pd, pe = _front(kind, "pid")
    out = [e / pe[pd <= d].min() for d, e in zip(*_front(kind, "mpc")) if np.any(pd <= d)]
    return np.array(out)


@pytest.mark.parametrize("kind", ["nominal", "cvar"])
def test_the_pid_dominates_both_robot_fronts_as_the_readme_says(kind):
    intervals = compare.dominance({f: _front(kind, f) for f in ("pid", "mpc")})
    assert intervals and {iv["winner"] for iv in intervals} == {"pid"}
    assert "The PID dominates both fronts at every RMS Δu." in PARAGRAPH


@pytest.mark.parametrize("kind", ["nominal", "cvar"])
def test_readme_front_ratios_are_the_csvs(kind):
    r = _ratios(kind)
    text = f"{r.min():.1f}-{r.max():.1f}× lower"
    assert text in PARAGRAPH, text
    assert f"(median {np.median(r):.1f}×)" in PARAGRAPH


def _best(kind, family):
    d, e = _front(kind, family)
    i = int(np.argmin(e))
    return f"{e[i] * 1e3:.2f}".rstrip("0"), f"{d[i]:.2f}"


def test_readme_best_points_are_the_csvs():
    for kind, family, template in [
            ("nominal", "pid", "its best is {} mrad at {} A"),
            ("nominal", "mpc", "the MPC's {} mrad at {} A"),
            ("cvar", "pid", "{} mrad at {} A against the MPC's best"),
            ("cvar", "mpc", "MPC's best, {} mrad at {} A")]:
        text = template.format(*_best(kind, family))
        assert text in PARAGRAPH, text
