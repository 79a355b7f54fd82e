"""The README's statements on how much of a tuned pendulum score is quantiser luck follow
from the recorded `benchmarks/loss_ruggedness.py` tables (docs/benchmarks/), and its local
challenges of the shipped files from the recorded `benchmarks/challenge_shipped.py` JSONs.

No rollout is run: the tables are the benchmark's output; what is checked is that the
README's numbers are those tables' (the ruggedness, the luck of the best scores, the order
by the noise-averaged loss, the PID-MPC gap in expectation)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]
README = " ".join((ROOT / "README.md").read_text().split())
RECORDS = ROOT / "docs" / "benchmarks"


def _table(name: str) -> dict:
    """{(method, criterion): (at point, min, p10, median)} of one recorded run."""
    out = {}
    for line in (RECORDS / name).read_text().splitlines():
        m = re.match(r"\| (\S+).*? \| (spec's|noise-averaged) \| \+-2 % \| ([^|]+)\|([^|]+)\|"
                     r"([^|]+)\|([^|]+)\|", line)
        if m:
            out[(m.group(1), m.group(2))] = tuple(float(m.group(i)) for i in range(3, 7))
    return out


PID = _table("loss_ruggedness_pendulum_pid.txt")
MPC = _table("loss_ruggedness_pendulum_mpc.txt")
METHODS = ("shipped", "random", "grid", "cma-es", "optuna-tpe", "nelder-mead")


def test_the_records_hold_every_method_on_both_criteria():
    assert set(PID) == {(m, c) for m in METHODS for c in ("spec's", "noise-averaged")}
    assert ("shipped", "noise-averaged") in MPC


def test_readme_luck_figures_are_the_records():
    # "within +-2 % of any of these gains the loss moves by up to 2 %": the median of
    # every box lies within 2.5 % of its best point (measured 0.5-2.3 %)
    rise = [PID[(m, "spec's")][3] / PID[(m, "spec's")][0] - 1 for m in METHODS]
    assert max(rise) < 0.025 and "the loss moves by up to 2 %" in README
    # "every method's best PID score is about 1.8 % quantiser luck" (the two best: 1.8, 1.9 %)
    luck = {m: PID[(m, "noise-averaged")][0] / PID[(m, "spec's")][0] - 1 for m in METHODS}
    assert abs(luck["shipped"] - 0.018) < 0.0005 and abs(luck["optuna-tpe"] - 0.019) < 0.0005
    assert "about 1.8 % quantiser luck" in README
    # "the shipped point is the worst of the six by 0.6 % and Nelder-Mead's the best"
    noisy = {m: PID[(m, "noise-averaged")][0] for m in METHODS}
    assert max(noisy, key=noisy.get) == "shipped" and min(noisy, key=noisy.get) == "nelder-mead"
    assert f"{100 * (noisy['shipped'] / noisy['nelder-mead'] - 1):.1f} %" == "0.6 %"
    assert "the worst of the six by 0.6 % and Nelder–Mead's the best" in README
    # "while the MPC's score carries 0.01 %"
    mpc = MPC[("shipped", "noise-averaged")][0] / MPC[("shipped", "spec's")][0] - 1
    assert f"{100 * mpc:.2f} %" == "0.01 %" and "the MPC's score carries 0.01 %" in README
    # "the PID-MPC gap (41.5 %, 44 % in expectation)"
    gap = PID[("shipped", "spec's")][0] / MPC[("shipped", "spec's")][0] - 1
    gap_e = PID[("shipped", "noise-averaged")][0] / MPC[("shipped", "noise-averaged")][0] - 1
    assert (f"{100 * gap:.1f}", round(100 * gap_e)) == ("41.5", 44)
    assert "the PID-MPC gap (41.5 %, 44 % in expectation)" in README


VEL_PID = _table("loss_ruggedness_robot_velocity_pid.txt")
VEL_MPC = _table("loss_ruggedness_robot_velocity_mpc.txt")


def test_readme_robot_velocity_luck_is_the_records():
    """'the shipped MPC scores 103.36 (+15.2 %), the shipped PID 88.47 (+4.3 %, still the
    best of the five methods' PID points), so the PID's velocity edge is 16.8 %'."""
    mpc = VEL_MPC[("shipped", "noise-averaged")][0], VEL_MPC[("shipped", "spec's")][0]
    pid = VEL_PID[("shipped", "noise-averaged")][0], VEL_PID[("shipped", "spec's")][0]
    assert f"{mpc[0]:.2f} (+{100 * (mpc[0] / mpc[1] - 1):.1f} %)" == "103.36 (+15.2 %)"
    assert f"{pid[0]:.2f} (+{100 * (pid[0] / pid[1] - 1):.1f} %" == "88.47 (+4.3 %"
    noisy = {m: v[0] for (m, c), v in VEL_PID.items() if c == "noise-averaged"}
    assert len(noisy) == 5 and min(noisy, key=noisy.get) == "shipped"
    assert f"{100 * (mpc[0] / pid[0] - 1):.1f}" == "16.8"
    for quoted in ("103.36 (+15.2 %)", "88.47 (+4.3 %, still the best of the five",
                   "velocity edge is 16.8 % in expectation"):
        assert quoted in README, quoted


NOISY_PID = _table("loss_ruggedness_pendulum_pid_noise_averaged.txt")


def test_readme_ruggedness_of_the_noise_averaged_pendulum_criterion_is_the_record():
    """'the box medians lie 0.02-0.41 % above the point (0.5-2.3 % before), and among 256
    random points within +-2 % of the shipped gains one scores 0.011 % below the file
    (Optuna's box: 0.015 % below)'; the tuners' order (0.07 % apart) is inside it."""
    assert set(m for m, _ in NOISY_PID) == set(METHODS)
    rise = [NOISY_PID[(m, "spec's")][3] / NOISY_PID[(m, "spec's")][0] - 1 for m in METHODS]
    assert f"{100 * min(rise):.2f}-{100 * max(rise):.2f} %" == "0.02-0.41 %"
    old = [PID[(m, "spec's")][3] / PID[(m, "spec's")][0] - 1 for m in METHODS]
    assert f"{100 * min(old):.1f}-{100 * max(old):.1f} %" == "0.5-2.3 %"
    shipped = NOISY_PID[("shipped", "spec's")][0]
    below = {m: 100 * (1 - NOISY_PID[(m, "spec's")][1] / shipped) for m in ("shipped", "optuna-tpe")}
    assert (f"{below['shipped']:.3f}", f"{below['optuna-tpe']:.3f}") == ("0.011", "0.015")
    gap = 100 * (NOISY_PID[("optuna-tpe", "spec's")][0] / shipped - 1)
    assert f"{gap:.2f}" == "0.07" and gap < 100 * max(rise)
    for quoted in ("box medians lie 0.02-0.41 % above the point (0.5-2.3 % before)",
                   "one scores 0.011 % below the file (Optuna's box: 0.015 % below)"):
        assert quoted in README, quoted


CHALLENGES = [  # (record, evaluations a group, how the README quotes each run's best and file)
    ("challenge_shipped_pendulum_pid_noise_averaged.json", 512, "best {best:.2f} against {file:.2f}"),
    # The shipped position pair (2026-12-22); the seventh search's pair had
    # challenge_shipped_robot_position_noise_averaged{,_sigma03}.json.
    ("tenth_search/challenge_shipped_robot_position.json", 256, "{best:.5g} against {file:.5g}"),
    ("tenth_search/challenge_shipped_robot_position_sigma03.json", 256,
     "{best:.5g} against {file:.5g}"),
]


@pytest.mark.parametrize("record, evaluations, quote", CHALLENGES, ids=[c[0] for c in CHALLENGES])
def test_readme_local_challenges_of_the_shipped_files_are_the_records(record, evaluations, quote):
    """'From the pendulum PID file a local CMA-ES (512 evaluations a group, sigma 0.05) finds
    nothing lower either (best 2460.76 against 2457.92)', and the same of the robot position
    pair at sigma 0.05 and 0.3 (benchmarks/challenge_shipped.py): each record is of today's
    shipped file, found nothing lower, and is what the README quotes."""
    import json

    for run in json.loads((RECORDS / record).read_text()):
        shipped = (ROOT / run["shipped"]).read_text()
        assert f"loss = {run['shipped_loss64']!r}" in shipped  # the challenge was of this file
        assert not run["beaten"] and run["best_found64"] > run["shipped_loss64"]
        assert all(row["evaluations"] == evaluations for row in run["rows"])
        quoted = quote.format(best=run["best_found64"], file=run["shipped_loss64"])
        assert quoted in README, (run["problem"], quoted)
