"""`jaxmpc compare` (jaxmpc.compare): spec validation, fronts, the CLI writes its outputs.

Tiny: the pendulum on a 1 s window of three 0.25 s velocity steps, 8 candidates
per family, 1 nominal + 2 distribution variants (seconds after compiling).
"""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from jaxmpc import cli, compare

TINY = """
[compare]
plant = "pendulum"
task = "velocity"
duration = 1.0
du_weights = [0.0, 10.0, 1000.0]
[reference]
velocity_steps = [0.0, 1.0, 2.0]
step_duration = 0.25
[nominal.grid]
"payload.mass" = [0.0]
[distribution]
samples = 2
[distribution.random]
"payload.mass" = {dist = "uniform", low = 0.0, high = 0.05}
"model.inertia_pivot" = {dist = "lognormal", sigma = 0.1}
[pid]
kp = [0.1, 100.0]
ki = [1.0, 1.0e4]
fixed = {kd = 0.0, tau_f = 0.0}
[mpc]
hp = [1.0, 64.0]
[budget]
n_screen = 8
"""


def test_compare_cli_writes_fronts_and_table(tmp_path, capsys):
    spec = tmp_path / "tiny.toml"
    spec.write_text(TINY)
    out = tmp_path / "out"
    assert cli.main(["compare", str(spec), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert (out / "fronts.png").stat().st_size > 1000
    rows = list(csv.DictReader(open(out / "fronts.csv")))
    assert {r["front"] for r in rows} == {"nominal", "cvar"}
    assert {r["family"] for r in rows} == {"pid", "mpc"}
    summary = json.loads((out / "summary.json").read_text())
    assert len(summary["verdict"]) == 2 and "dominates" in printed
    # Each family's front is non-dominated: error falls strictly as RMS du grows.
    for front in ("nominal", "cvar"):
        for fam in ("pid", "mpc"):
            pts = [(float(r["rms_du_A"]), float(r["rms_error"])) for r in rows
                   if r["front"] == front and r["family"] == fam]
            pts.sort()
            assert all(b[1] < a[1] for a, b in zip(pts, pts[1:]))
    # A rerun of the same spec is cached; another spec into the same folder refuses.
    assert cli.main(["compare", str(spec), "--out", str(out)]) == 0
    spec.write_text(TINY.replace("n_screen = 8", "n_screen = 4"))
    assert cli.main(["compare", str(spec), "--out", str(out)]) == 2


def test_compare_splits_n_screen_over_each_familys_groups(tmp_path):
    """Equal effort: both families screen n_screen candidates, however many static
    groups each has (here 2 PID groups of 4 against 1 MPC group of 8)."""
    spec = tmp_path / "split.toml"
    spec.write_text(TINY.replace("[mpc]\n", "[pid.static]\nanti_windup = ['clamp', 'none']\n[mpc]\n"))
    out = tmp_path / "out"
    assert cli.main(["compare", str(spec), "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["candidates"] == {"pid": 8, "mpc": 8}


@pytest.mark.parametrize("edit, message", [
    (("du_weights = [0.0, 10.0, 1000.0]", "du_weights = [-1.0]"), "compare.du_weights"),
    (("[pid]\n", "[pid]\nkq = [1.0, 2.0]\n"), "pid.kq"),
    (("n_screen = 8", "n_screen = 1"), "budget.n_screen"),
    (("sigma = 0.1", "sigma = -0.1"), "distribution.random"),
    (("[mpc]\nhp = [1.0, 64.0]", "[mpc]\nhp = [1.0, 64.0]\n[mpc.static]\nreference = ['x']"),
     "mpc.static"),
])
def test_compare_spec_is_validated_before_compiling(tmp_path, edit, message):
    spec = tmp_path / "bad.toml"
    spec.write_text(TINY.replace(*edit))
    with pytest.raises(ValueError, match=message.replace(".", r"\.")):
        compare.load_spec(spec)


def test_nondominated_and_dominance():
    x = np.array([1.0, 2.0, 3.0, 1.5, 4.0])
    y = np.array([5.0, 3.0, 1.0, 6.0, 2.0])
    assert compare.nondominated(x, y).tolist() == [0, 1, 2]
    iv = compare.dominance({"pid": (np.array([1.0, 2.0]), np.array([1.0, 0.5])),
                            "mpc": (np.array([0.5, 3.0]), np.array([2.0, 0.1]))})
    assert [(r["winner"], r["lo"], r["hi"]) for r in iv] == [
        ("mpc", 0.5, 1.0), ("pid", 1.0, 3.0), ("mpc", 3.0, math.inf)]
    assert iv[0]["alone"] and not iv[1]["alone"]
    # CVaR matches tuning.aggregate
    from jaxmpc import tuning
    import jax.numpy as jnp
    v = np.array([3.0, 1.0, 4.0, 1.0, 5.0, 9.0])
    assert math.isclose(compare.cvar(v, 0.25), float(tuning.aggregate(
        jnp.asarray(v), tuning.Objective("cvar", 0.25))), rel_tol=1e-6)


def test_refinement_adds_local_candidates_around_each_pick_and_never_loses(tmp_path):
    """[budget] refine_rounds: each round adds refine_per_pick x weights x fronts local
    candidates around a family's weighted picks (the same for both families); they join
    the screen, and no weight's picked objective gets worse than the screening's."""
    spec = tmp_path / "refine.toml"
    spec.write_text(TINY.replace("n_screen = 8", "n_screen = 8\nrefine_rounds = 2\n"
                                                 "refine_per_pick = 4"))
    out = tmp_path / "out"
    assert cli.main(["compare", str(spec), "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["screened"] == {"pid": 8, "mpc": 8}
    for fam in ("pid", "mpc"):
        refined = summary["candidates"][fam] - summary["screened"][fam]
        # 2 rounds x 4 per pick x 3 weights x 2 fronts, less points seen before.
        assert 0 < refined <= 2 * 4 * 3 * 2
        assert summary["evaluations"][fam] >= summary["candidates"][fam]
        for kind in ("nominal", "cvar"):
            po = summary["pick_objective"][kind][fam]
            assert all(b <= a for a, b in zip(po["screened"], po["refined"]))
    rows = list(csv.reader(open(out / "candidates.csv")))
    assert len(rows) - 1 == sum(summary["candidates"].values())
