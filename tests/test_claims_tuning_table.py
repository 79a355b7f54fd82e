"""The README's tuning table and its PID-against-MPC ratios are the shipped files' numbers.

Each "after" cell of the table in README's "A fair comparison" section (loss, rho, min
tension) must equal what the shipped gains file records, to the digits printed; the
ratios the text states (the robot PID's edge over the MPC) must follow from those files.
No rollout is run: the files' own numbers are checked against a re-evaluation by
`tests/test_search.py::test_shipped_gains_satisfy_constraints`.
"""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]
README = (ROOT / "README.md").read_text()
PAPER = ROOT / "sweeps" / "paper"

ROWS = {  # README row label -> shipped file
    "pendulum velocity, PID": "tuned_pid_pendulum_velocity.toml",
    "pendulum velocity, MPC": "tuned_mpc_pendulum_velocity.toml",
    "robot position, PID": "tuned_pid_robot_position.toml",
    "robot position, MPC": "tuned_mpc_robot_position.toml",
    "robot velocity, PID": "tuned_pid_robot_velocity.toml",
    "robot velocity, MPC": "tuned_mpc_robot_velocity.toml",
}


def _meta(name: str) -> dict:
    return tomllib.loads((PAPER / name).read_text())["metadata"]


def _after_cell(label: str) -> list[str]:
    """The numbers of the row's "after" cell: loss, rho[, min tension]."""
    row = re.search(rf"^\| {re.escape(label)} \| [^|]* \| ([^|]*) \|", README, re.M)
    assert row, f"README has no tuning-table row {label!r}"
    return re.findall(r"[0-9][0-9.e-]*", row.group(1))


def _agrees(printed: str, value: float) -> bool:
    """`value` rounds to `printed` (its last printed digit)."""
    decimals = len(printed.split(".")[1]) if "." in printed else 0
    return abs(value - float(printed)) <= 0.5 * 10.0 ** -decimals * (1 + 1e-9)


@pytest.mark.parametrize("label", ROWS)
def test_readme_tuning_table_is_the_shipped_files(label):
    meta = _meta(ROWS[label])
    cell = _after_cell(label)
    assert _agrees(cell[0], meta["criterion"]["loss"]), (label, cell[0])
    assert _agrees(cell[1], meta["constraints"]["rho"]), (label, cell[1])
    if meta["plant"] == "cable_robot":
        assert _agrees(cell[2], meta["constraints"]["min_tension"]), (label, cell[2])


def test_readme_pid_edges_on_the_robot_follow_from_the_files():
    """'the PID wins both tasks, by 8.3x in position and by 5.8 % in velocity'."""
    loss = {k: _meta(v)["criterion"]["loss"] for k, v in ROWS.items()}
    position = loss["robot position, MPC"] / loss["robot position, PID"]
    velocity = 100 * (loss["robot velocity, MPC"] / loss["robot velocity, PID"] - 1)
    stated = re.search(r"the PID wins both tasks, by ([0-9.]+)x in position and by ([0-9.]+) % "
                       r"in velocity", README.replace("\n", " "))
    assert stated, "README no longer states the robot PID's edges"
    assert _agrees(stated.group(1), position) and _agrees(stated.group(2), velocity)


def test_readme_mpc_edge_on_the_pendulum_follows_from_the_files():
    """'the MPC wins with the preview law (1722 against 2458, the PID 42.7 % worse)'."""
    pid = _meta(ROWS["pendulum velocity, PID"])["criterion"]["loss"]
    mpc = _meta(ROWS["pendulum velocity, MPC"])["criterion"]["loss"]
    stated = re.search(r"the MPC wins with the preview law \(([0-9]+) against ([0-9]+), the PID "
                       r"([0-9.]+) % worse\)", README.replace("\n", " "))
    assert stated, "README no longer states the pendulum MPC's edge"
    assert _agrees(stated.group(1), mpc) and _agrees(stated.group(2), pid)
    assert _agrees(stated.group(3), 100 * (pid / mpc - 1))


BASELINES = ROOT / "docs" / "benchmarks"
VELOCITY_PID_RUNS = {  # README wording -> the benchmark's JSON (tuning_baselines.py --json)
    "box": "tuning_baselines_robot_velocity_pid_float64.json",
    "cmaes": "tuning_baselines_robot_velocity_pid_float64_cmaes.json",
}


def test_robot_velocity_reduced_baselines_are_the_benchmarks_numbers():
    """Every loss docs/issue12_baselines.md quotes for the CPU-reduced float64 robot velocity
    PID baselines (2026-12-18; the README summarises them) is in the benchmark's recorded
    output (3 decimals, as printed), and the stated order holds."""
    import json

    doc = (ROOT / "docs" / "issue12_baselines.md").read_text()
    text = doc[doc.index("## Robot velocity PID in float64 (2026-12-18)"):]
    text = text[:text.index("## Robot velocity MPC in float64")]
    losses = {}
    for run, name in VELOCITY_PID_RUNS.items():
        for row in json.loads((BASELINES / name).read_text())[0]["rows"]:
            method = "tuner" if row["method"].startswith("tuner") else row["method"]
            losses[(run, method)] = row["loss64"]
    quoted = {("box", "tuner"): "83.888", ("cmaes", "tuner"): "83.400",
              ("box", "cma-es"): "83.354", ("box", "nelder-mead"): "83.719",
              ("box", "optuna-tpe"): "83.858", ("box", "grid"): "86.239",
              ("box", "random"): "85.904"}
    for key, shown in quoted.items():
        assert shown in text, (key, shown)
        digits = len(shown.split(".")[1])
        assert f"{losses[key]:.{digits}f}" == shown, (key, losses[key], shown)
    # The CMA-ES baseline is the same in both runs (same seed and budget) and stays best.
    assert losses[("box", "cma-es")] == losses[("cmaes", "cma-es")]
    assert losses[("box", "cma-es")] < losses[("cmaes", "tuner")] < losses[("box", "nelder-mead")]
    assert "0.06 % behind the CMA-ES baseline" in text
    assert abs(losses[("cmaes", "tuner")] / losses[("box", "cma-es")] - 1.0006) < 0.00005


RECHECK_RTOL = 1e-4  # a file's loss re-checked by two benchmark runs of different code

FULL_BUDGET = {  # shipped file -> (baselines benchmarks at its search's budget, the one
    # that beats it as the README names it, or False)
    "tuned_pid_robot_velocity.toml": (("tuning_baselines_robot_velocity_pid_full_cmaes.json",
                                       "tuning_baselines_robot_velocity_pid_full_others.json"),
                                      False),
    "tuned_mpc_robot_velocity.toml": (("tuning_baselines_robot_velocity_mpc_full_cmaes.json",
                                       "tuning_baselines_robot_velocity_mpc_full_others.json",
                                       "tuning_baselines_robot_velocity_mpc_full_nm.json"),
                                      False),
    # The position pair under the tension margin (installed 2026-12-22): the tenth search's
    # PID and the ninth search's MPC, each against the baselines run at its budget so far
    # (PENDING names the rest). The seventh search's pair had the *_noise_averaged* JSONs.
    "tuned_pid_robot_position.toml": (("tenth_search/baselines_pid_nm.json",
                                       "tenth_search/baselines_pid_tpe.json",
                                       "tenth_search/baselines_pid_cmaes.json",
                                       "tenth_search/baselines_pid_random_grid.json"), False),
    "tuned_mpc_robot_position.toml": (("ninth_search/baselines_mpc_optuna.json",
                                       "tenth_search/baselines_mpc_cmaes_random_grid.json",
                                       "tenth_search/baselines_mpc_nm.json"), False),
    # The pendulum pair on its noise-averaged criterion (2026-12-21). On the deterministic one
    # before it, Optuna's TPE beat the PID file (tuning_baselines_pendulum_pid_full.json).
    "tuned_pid_pendulum_velocity.toml": (("tuning_baselines_pendulum_pid_noise_averaged.json",
                                          "tuning_baselines_pendulum_pid_noise_averaged_2.json"),
                                         False),
    "tuned_mpc_pendulum_velocity.toml": (("tuning_baselines_pendulum_mpc_noise_averaged.json",),
                                         False),
}


def _full_budget_runs(shipped: str) -> list[dict]:
    """The recorded full-budget benchmarks of a shipped file (FULL_BUDGET's JSONs, in order);
    each run's first row is the tuner's, re-checked."""
    import json

    return [json.loads((BASELINES / name).read_text())[0] for name in FULL_BUDGET[shipped][0]]


def _shown(loss: float) -> str:
    """A loss as the README's baseline table prints it: 4 significant digits below 0.01,
    5 below 1, else 3 decimals (2 above 100)."""
    return (f"{loss:.4g}" if loss < 0.01 else f"{loss:.5g}" if loss < 1
            else f"{loss:.{2 if loss > 100 else 3}f}")


@pytest.mark.parametrize("shipped", FULL_BUDGET)
def test_full_budget_baselines_ran_against_the_shipped_file_and_readme_quotes_them(shipped):
    """The recorded full-budget benchmark is of the shipped file (its loss and its budget,
    so a re-installed file makes it stale), whether a baseline in it scores lower is what
    the README says (a beaten file must be named: "<method> beats the shipped file"; none is
    now, the deterministic pendulum PID was by Optuna's TPE until 2026-12-21), and
    the README quotes its losses (3 decimals, 2 above 100; 5 significant digits below 1, 4 below 0.01)."""
    beaten = FULL_BUDGET[shipped][1]
    runs = _full_budget_runs(shipped)
    out = runs[0]
    meta = _meta(shipped)
    tuner = out["rows"][0]
    # Later runs re-check the same file under today's code: the one-step FK of 2026-12-20
    # moved the position MPC's float64 loss by 1.6e-5 relative (its golden rows by <= 3e-7).
    assert all(run["rows"][0]["loss64"] == pytest.approx(tuner["loss64"], rel=RECHECK_RTOL)
               for run in runs)
    baselines = [row for run in runs for row in run["rows"][1:]]
    assert tuner["loss64"] == pytest.approx(meta["criterion"]["loss"], rel=1e-12)
    used = meta["budget"]["rollouts"] + meta["budget"]["gradient_evaluations"]
    assert tuner["evaluations"] == used // out["variants"]
    text = README[README.index("At the shipped searches' own budget"):]
    text = text[:text.index("**How much of a score is luck**")].replace("\n", " ")
    assert any(r["loss64"] < tuner["loss64"] for r in baselines) == bool(beaten)
    if beaten:  # the README names the baseline that beats the file
        assert f"{beaten} beats the shipped file" in text
    assert "the tuner is best on all four" in text
    for row in (tuner, *baselines):
        assert row["evaluations"] <= tuner["evaluations"]
        assert _shown(row["loss64"]) in text, (row["method"], _shown(row["loss64"]))


BASELINE_COLUMNS = ("random", "grid", "cma-es", "optuna-tpe", "nelder-mead")  # README order
NOT_RUN = "not run yet"
PENDING = {  # README row -> the baselines not yet run at its shipped file's budget (shown NOT_RUN);
    # none now: every baseline has run against every shipped file (the position pair's last on
    # 2026-12-22). A re-installed file lists here what has not run against it yet.
}


@pytest.mark.parametrize("label", ROWS)
def test_readme_baseline_table_row_is_its_benchmarks_row(label):
    """Each row of the README's baseline table is, cell for cell, the full-budget benchmark
    of its shipped file: the tuner's loss in bold, then every baseline in the README's column
    order, then the evaluations each. Every column must have run, but those PENDING names
    (printed NOT_RUN); on failure the message is the row to paste."""
    runs = _full_budget_runs(ROWS[label])
    tuner = runs[0]["rows"][0]
    losses = {row["method"]: row["loss64"] for run in runs for row in run["rows"][1:]}
    missing = {m for m in BASELINE_COLUMNS if m not in losses}
    assert missing == PENDING.get(label, set()), f"{label}: no full-budget run of {missing}"
    expected = (f"| {label} | **{_shown(tuner['loss64'])}** | "
                + " | ".join(_shown(losses[m]) if m in losses else NOT_RUN
                             for m in BASELINE_COLUMNS)
                + f" | {tuner['evaluations']:,} |")
    table = README[README.index("At the shipped searches' own budget"):]
    shown = re.search(rf"^\| {re.escape(label)} \|.*$", table, re.M)
    assert shown and shown.group(0) == expected, f"README row should read:\n{expected}"


MORE_BUDGET = {  # (shipped file, budget scale) -> CMA-ES given that multiple of its search's
    # evaluations (`tuning_baselines.py --budget-scale`): the harder challenge a reviewer runs
    ("tuned_pid_robot_position.toml", 2.0): "tenth_search/challenge_pid_cmaes_x2.json",
    ("tuned_pid_robot_position.toml", 4.0): "tenth_search/challenge_pid_cmaes_x4.json",
    ("tuned_mpc_robot_position.toml", 2.0): "tenth_search/challenge_mpc_cmaes_x2.json",
}


@pytest.mark.parametrize("shipped,scale", MORE_BUDGET)
def test_readme_cmaes_given_more_budget_is_the_record(shipped, scale):
    """The record is CMA-ES against the shipped file at `scale` times its search's budget
    (the tuner's row is the file's loss; CMA-ES spent more than scale - 1 and at most scale
    times its evaluations), and the README quotes its loss and says whether it beats the file
    ("beats the shipped file at <scale>x")."""
    import json

    run = json.loads((BASELINES / MORE_BUDGET[shipped, scale]).read_text())[0]
    tuner, cma = run["rows"]
    assert run["budget_scale"] == scale and cma["method"] == "cma-es"
    assert tuner["loss64"] == pytest.approx(_meta(shipped)["criterion"]["loss"], rel=1e-12)
    assert (scale - 1) * tuner["evaluations"] < cma["evaluations"] <= scale * tuner["evaluations"]
    text = README[README.index("Given more evaluations"):][:700].replace("\n", " ")
    assert _shown(cma["loss64"]) in text
    assert (cma["loss64"] < tuner["loss64"]) == (f"beats the shipped file at {scale:g}x" in text)
