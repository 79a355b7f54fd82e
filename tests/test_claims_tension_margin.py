"""The README's statement that the robot position files searched on one noise-free
realisation (the sixth search's, shipped until 2026-12-21) break their tension floor under a
hundredth of an encoder count of noise follows from the recorded
`benchmarks/tension_margin.py --noise 7.67e-6 --seeds 4 --dtypes float64` output
(docs/benchmarks/tension_margin_robot_position_001count.txt); the seventh and ninth
searches' numbers, which the README quotes, are their files'; and the tenth search's PID
with the ninth search's MPC, the README's shipped pair since 2026-12-22, are the shipped
files.

No rollout is run: the record is the benchmark's output (the files' check on their tuning
variants, noise-free and through 4 draws a payload); what is checked is that the README's
numbers are the record's and that the record is of the files it names (its noise-free
objective is the one each file records)."""

from __future__ import annotations

import json
import re
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]
README = " ".join((ROOT / "README.md").read_text().split())
RECORDS = ROOT / "docs" / "benchmarks"
BEFORE = RECORDS / "tension_margin_robot_position_001count.txt"  # the sixth search's files
UNSEEN = RECORDS / "tension_margin_robot_position_unseen_draws.txt"  # the seventh search's
UNSEEN_32 = RECORDS / "tension_margin_robot_position_unseen_draws_32.txt"  # the same, 32 draws
LINE = re.compile(r"(tuned_\w+)\.toml float64 noise (\S+): min tension per variant \[(.*?)\] N "
                  r"\(min (\S+)\); objective (\S+); feasible (True|False)")
FILES = ("tuned_pid_robot_position", "tuned_mpc_robot_position")  # as the record names them
REPLACED = {name: RECORDS / f"sixth_search_robot_position_{c}.toml"
            for name, c in zip(FILES, ("pid", "mpc"))}  # the files BEFORE checked
SEVENTH = {name: RECORDS / f"seventh_search_robot_position_{c}.toml"
           for name, c in zip(FILES, ("pid", "mpc"))}  # shipped 2026-12-21 to 2026-12-22
SHIPPED = {name: ROOT / "sweeps" / "paper" / f"{name}.toml" for name in FILES}
FILE_RTOL = 1e-4  # the record is a re-check under today's code of the file's recorded loss


def _record(path: Path) -> dict:
    """{(file, noisy): (min tension [N], objective, feasible, per-variant tensions [N])}."""
    out = {}
    for m in LINE.finditer(" ".join(path.read_text().split())):
        per_variant = tuple(float(x) for x in m.group(3).split())
        out[(m.group(1), float(m.group(2)) > 0)] = (float(m.group(4)), float(m.group(5)),
                                                    m.group(6) == "True", per_variant)
    return out


def _loss_change(rec: dict) -> tuple[float, ...]:
    """Per file (FILES order): the noisy objective's change from the noise-free one [%]."""
    return tuple(100 * (rec[(name, True)][1] / rec[(name, False)][1] - 1) for name in FILES)


@pytest.mark.parametrize("record, files",
                         [(BEFORE, REPLACED), (UNSEEN, SEVENTH), (UNSEEN_32, SEVENTH)],
                         ids=["before", "unseen", "unseen_32"])
def test_the_record_is_of_the_files_it_names(record, files):
    """Its noise-free line (the spec's own variants) re-checks each file's recorded loss."""
    rec = _record(record)
    for name in FILES:
        meta = tomllib.loads(files[name].read_text())["metadata"]
        tension, objective, feasible, _ = rec[(name, False)]
        assert objective == pytest.approx(meta["criterion"]["loss"], rel=FILE_RTOL)
        assert feasible and tension >= meta["constraints"]["tension_floor"]


def test_readme_tension_floor_under_a_hundredth_count_is_the_record():
    rec = _record(BEFORE)
    pid, mpc = (rec[(name, True)] for name in FILES)
    assert not pid[2] and not mpc[2]  # both infeasible under the noise
    assert (f"{pid[0]:.3f}", f"{mpc[0]:.3f}") == ("-0.068", "-0.085")
    assert "PID −0.068 N, MPC −0.085 N" in README and "(−0.085 N MPC, −0.068 N PID;" in README
    rise = tuple(f"{r:.1f}" for r in _loss_change(rec))
    assert rise == ("22.8", "1.0")
    assert "the PID's loss rose 22.8 %, the MPC's 1.0 %" in README


def test_readme_seventh_search_numbers_are_its_files():
    """'PID 0.0024582, MPC 0.0214626, the PID's edge 8.7x': the seventh search's files (the
    first noise-averaged position searches), each feasible on all of its 8 variants (4 draws
    a payload)."""
    meta = {c: tomllib.loads(SEVENTH[name].read_text())["metadata"]
            for c, name in zip(("pid", "mpc"), FILES)}
    for m in meta.values():
        assert m["constraints"]["feasible"] and m["criterion"]["variants"] == 8
        assert m["constraints"]["min_tension"] >= m["constraints"]["tension_floor"]
    pid, mpc = meta["pid"]["criterion"]["loss"], meta["mpc"]["criterion"]["loss"]
    assert (f"{pid:.5g}", f"{mpc:.6g}", f"{mpc / pid:.1f}") == ("0.0024582", "0.0214626", "8.7")
    assert "PID 0.0024582, MPC 0.0214626, the PID's edge 8.7x" in README
    assert "the PID still wins, by 8.7×" in README


def test_readme_shipped_files_on_unseen_draws_are_the_record():
    """'On 8 draws a payload that the search never saw no cable pushes (minimum tensions PID
    0.099 N, MPC 0.015 N), but ... the MPC dips under it on 7 of its 8 no-payload draws; the
    losses move by +2.6 % (PID) and -0.2 % (MPC)'."""
    rec = _record(UNSEEN)
    pid, mpc = (rec[(name, True)] for name in FILES)
    assert not pid[2] and not mpc[2] and min(pid[0], mpc[0]) > 0  # under the floor, taut
    assert (f"{pid[0]:.3f}", f"{mpc[0]:.3f}") == ("0.099", "0.015")
    assert "(minimum tensions PID 0.099 N, MPC 0.015 N)" in README
    no_payload = mpc[3][:len(mpc[3]) // 2]  # payload 0 first: 8 draws a payload, 2 payloads
    assert sum(t < 0.1 for t in no_payload) == 7 and sum(t < 0.1 for t in pid[3]) == 1
    assert "the MPC dips under it on 7 of its 8 no-payload draws, the PID on 1 of 16" in README
    move = tuple(f"{r:+.1f}" for r in _loss_change(rec))
    assert move == ("+2.6", "-0.2")
    assert "the losses move by +2.6 % (PID) and −0.2 % (MPC)" in README


def test_readme_shipped_files_on_32_unseen_draws_are_the_record():
    """'On 32 more draws a payload ... the PID on 1 of 32 (-0.019 N), the MPC on 4 of 32 (down
    to -0.049 N); under the floor on 13 and 21 of 32; every 0.2 kg draw stays above 0.18 N;
    the losses move by +1.9 % and -0.2 %'."""
    rec = _record(UNSEEN_32)
    half = {name: len(rec[(name, True)][3]) // 2 for name in FILES}  # payload 0 first
    no_payload, payload = ({name: rec[(name, True)][3][:half[name]] for name in FILES},
                           {name: rec[(name, True)][3][half[name]:] for name in FILES})
    assert set(half.values()) == {32}
    pushed = tuple(sum(t < 0 for t in no_payload[name]) for name in FILES)
    under = tuple(sum(t < 0.1 for t in no_payload[name]) for name in FILES)
    lowest = tuple(f"{min(no_payload[name]):.3f}" for name in FILES)
    assert (pushed, under, lowest) == ((1, 4), (13, 21), ("-0.019", "-0.049"))
    assert min(min(payload[name]) for name in FILES) > 0.18
    text = ("both push a cable on some no-payload draws**: the PID on 1 of 32 (−0.019 N), the MPC "
            "on 4 of 32 (down to −0.049 N); under the floor on 13 and 21 of 32; every 0.2 kg draw "
            "stays above 0.18 N; the losses move by +1.9 % and −0.2 %")
    assert text in README
    assert tuple(f"{r:+.1f}" for r in _loss_change(rec)) == ("+1.9", "-0.2")


NINTH = {c: RECORDS / "ninth_search" / f"tuned_{c}_robot_position.toml" for c in ("pid", "mpc")}


def test_readme_ninth_search_numbers_are_its_files():
    """'with every tuning draw held 0.15 N above the floor, and the plain floor required on
    64 draws it never saw (both held: 0.185 N PID, 0.159 N MPC), PID 0.0037778 and MPC
    0.0418697, the PID's edge 11.1x': the ninth search's gains files, each feasible under
    the margin on its 8 tuning variants and above the plain floor on all 64 held out."""
    meta = {c: tomllib.loads(p.read_text())["metadata"] for c, p in NINTH.items()}
    for m in meta.values():
        con = m["constraints"]
        assert con["feasible"] and m["criterion"]["variants"] == 8
        assert con["tension_margin"] == 0.15 and con["holdout_variants"] == 64
        assert con["min_tension"] >= con["tuning_tension_floor"] == pytest.approx(0.25)
        assert con["holdout_min_tension"] >= con["tension_floor"]
        assert con["holdout_diverged_variants"] == 0 and con["edges"] == "none"
    pid, mpc = meta["pid"]["criterion"]["loss"], meta["mpc"]["criterion"]["loss"]
    held = tuple(f"{meta[c]['constraints']['holdout_min_tension']:.3f}" for c in ("pid", "mpc"))
    assert (f"{pid:.5g}", f"{mpc:.6g}", f"{mpc / pid:.1f}") == ("0.0037778", "0.0418697", "11.1")
    assert held == ("0.185", "0.159")
    assert ("(both held: 0.185 N PID, 0.159 N MPC), PID 0.0037778 and MPC 0.0418697, the "
            "PID's edge **11.1×**") in README


def test_readme_ninth_search_pid_is_beaten_by_the_recorded_baseline():
    """'A CMA-ES baseline at the PID search's budget then found a better PID (0.0033874,
    with a real derivative filter where the search had it off) ... with the baseline's PID
    the edge is 12.4x': the baseline record, at no more evaluations than the search's,
    feasible under the same constraints, against the search's file."""
    (out,) = json.loads((RECORDS / "ninth_search" / "baselines_pid_cmaes.json").read_text())
    rows = {r["method"].split(" ")[0]: r for r in out["rows"]}
    tuner, cma = rows["tuner"], rows["cma-es"]
    assert cma["evaluations"] <= tuner["evaluations"] and cma["feasible64"]
    assert tuner["loss64"] == pytest.approx(
        tomllib.loads(NINTH["pid"].read_text())["metadata"]["criterion"]["loss"], rel=1e-12)
    assert cma["params"]["tau_f"] > 100 * max(tuner["params"]["tau_f"])  # the filter on / off
    mpc = tomllib.loads(NINTH["mpc"].read_text())["metadata"]["criterion"]["loss"]
    assert (f"{cma['loss64']:.5g}", f"{mpc / cma['loss64']:.1f}") == ("0.0033874", "12.4")
    assert "found a better PID (0.0033874," in README and "the edge is 12.4×" in README


TENTH_PID = RECORDS / "tenth_search" / "tuned_pid_robot_position.toml"


def test_shipped_position_pair_is_the_tenth_pid_and_the_ninth_mpc():
    """The shipped files are the records' files, byte for byte: the tenth search's PID and
    the ninth search's MPC (whose own search with the tenth's local phase scored worse)."""
    assert SHIPPED["tuned_pid_robot_position"].read_text() == TENTH_PID.read_text()
    assert SHIPPED["tuned_mpc_robot_position"].read_text() == NINTH["mpc"].read_text()
    worse = tomllib.loads((RECORDS / "tenth_search" / "tuned_mpc_robot_position_cmaes_starts"
                           ".toml").read_text())["metadata"]["criterion"]["loss"]
    mpc = tomllib.loads(NINTH["mpc"].read_text())["metadata"]["criterion"]["loss"]
    assert worse > mpc and f"{worse:.6g}" == "0.0442632"
    assert "The same local phase gave the MPC 0.0442632, worse than its box phase's 0.0418697" in README


def test_readme_tenth_search_numbers_are_the_shipped_files():
    """'PID 0.0031779 (tau_f 0.30 ms, 6.2 % below that baseline at the same 10,429
    evaluations; held-out minimum tension 0.170 N) ... the PID's edge is 13.2x': the shipped
    PID, under the margin on its tuning draws and the plain floor on 64 held out, against the
    recorded CMA-ES baseline at the same budget, and against the shipped MPC."""
    meta = tomllib.loads(SHIPPED["tuned_pid_robot_position"].read_text())["metadata"]
    con, crit, budget = meta["constraints"], meta["criterion"], meta["budget"]
    assert con["feasible"] and con["tension_margin"] == 0.15 and con["holdout_variants"] == 64
    assert con["min_tension"] >= con["tuning_tension_floor"]
    assert con["holdout_min_tension"] >= con["tension_floor"] and con["edges"] == "none"
    assert budget["local"] == "cmaes_starts"
    pid = crit["loss"]
    mpc = tomllib.loads(SHIPPED["tuned_mpc_robot_position"].read_text())["metadata"]
    (out,) = json.loads((RECORDS / "ninth_search" / "baselines_pid_cmaes.json").read_text())
    cma = {r["method"]: r for r in out["rows"]}["cma-es"]
    evaluations = (budget["rollouts"] + budget["gradient_evaluations"]) // crit["variants"]
    assert out["rows"][0]["evaluations"] == evaluations == 10429  # the ninth's budget, the same
    assert (f"{pid:.5g}", f"{100 * (1 - pid / cma['loss64']):.1f}",
            f"{con['holdout_min_tension']:.3f}", f"{mpc['criterion']['loss'] / pid:.1f}") == (
        "0.0031779", "6.2", "0.170", "13.2")
    assert ("**PID 0.0031779** (tau_f 0.30 ms, 6.2 % below that baseline at the same 10,429 "
            "evaluations; held-out minimum tension 0.170 N)") in README
    assert "the PID's edge is 13.2×" in README
    tau_f = tomllib.loads(SHIPPED["tuned_pid_robot_position"].read_text())["pid"]["tau_f"]
    assert {f"{1e3 * t:.2f}" for t in tau_f} == {"0.30"}  # ms: the filter on


def test_readme_shipped_pair_on_32_further_unseen_draws_is_the_record():
    """'On 32 more draws a payload that neither search used (seed 2) the shipped pair keeps the
    plain floor on all 64 (PID 0.160 N, MPC 0.140 N) and no cable pushes'."""
    rec = _record(RECORDS / "tenth_search" / "unseen_draws_32_seed2.txt")
    for name in FILES:  # the record is of the shipped files
        meta = tomllib.loads(SHIPPED[name].read_text())["metadata"]
        assert rec[(name, False)][1] == pytest.approx(meta["criterion"]["loss"], rel=FILE_RTOL)
    noisy = [rec[(name, True)][3] for name in FILES]
    assert [len(t) for t in noisy] == [64, 64] and min(min(t) for t in noisy) >= 0.1
    assert tuple(f"{min(t):.3f}" for t in noisy) == ("0.160", "0.140")
    assert "keeps the plain floor on all 64 (PID 0.160 N, MPC 0.140 N) and no cable pushes" in README
