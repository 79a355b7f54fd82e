"""`jaxmpc reproduce`: the quick smoke run writes every figure and table with
finite numbers; the experiment specs reject unknown keys; the helpers
(gains file, grid, sinusoid fit) behave."""

import argparse
import csv
import math
import shutil

import numpy as np
import pytest

from jaxmpc import reproduce as rp
from jaxmpc import rollout as ro

FIGURES = ("fig2_pendulum.png", "fig4_robot_velocity.png", "fig5_robot_position.png",
           "fig6_pid_overshoot.png")
EXPERIMENTS = ("fig2_pendulum", "fig4_robot_velocity", "fig5_robot_position")
NUMERIC = ("rms_error", "max_error", "overshoot", "settling_time", "rms_current", "rms_du",
           "min_tension", "sse")


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    # gains="grid": exercise the grid-search fallback whether or not tuned files exist.
    result = rp.reproduce(out, quick=True, gains="grid", timing_calls=20, log=lambda *a: None)
    return out, result


def test_quick_run_writes_figures_and_tables(quick_run):
    out, result = quick_run
    for name in FIGURES:
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000, name
    for name in ("table.md", "experiments.csv", "timing.csv", "summary.json"):
        assert (out / name).stat().st_size > 0, name
    text = (out / "table.md").read_text()
    assert "Table I" in text and "Findings" in text and text == result["text"]


def test_quick_table_rows_are_finite(quick_run):
    out, _ = quick_run
    with open(out / "experiments.csv") as f:
        rows = list(csv.DictReader(f))
    assert [(r["experiment"], r["controller"]) for r in rows] == [
        (e, c) for e in EXPERIMENTS for c in ("mpc", "pid")]
    for r in rows:
        for key in NUMERIC:
            if key == "min_tension" and r["plant"] == "pendulum":
                assert r[key] == ""  # no cables
                continue
            assert math.isfinite(float(r[key])), (r["experiment"], r["controller"], key)
        assert r["diverged"] in ("True", "False")
        assert r["gains_source"].startswith("grid search") if r["controller"] == "pid" else True
    with open(out / "timing.csv") as f:
        timing = list(csv.DictReader(f))
    assert [t["key"] for t in timing] == ["pid", "pd", "velocity_mpc", "position_mpc", "floor"]
    for t in timing:
        assert 0 < float(t["median_us"]) < 1e6 and 0 < float(t["mean_us"]) < 1e6
    assert {float(t["paper_us"]) for t in timing if t["paper_us"]} == {506.0, 209.0, 281.0}


def test_quick_findings_are_reported(quick_run):
    _, result = quick_run
    found = result["findings"]
    assert [f["finding"][:3] for f in found] == ["(1)", "(2)", "(3)"]
    assert all(f["verdict"] for f in found)


def _spec_text(name="fig5_robot_position.toml"):
    return (rp.DEFAULT_SPECS_DIR / name).read_text()


def test_paper_specs_validate():
    specs = rp.load_specs()
    assert [(s.plant, s.task, s.Hp) for s in specs] == [
        ("pendulum", "velocity", 4.0), ("cable_robot", "velocity", 11.0),
        ("cable_robot", "position", 14.0)]
    assert [s.counts_per_rev for s in specs] == [65536, 8192, 8192]


@pytest.mark.parametrize("where, line, key", [
    ("top", "bogus = 1", "bogus"),
    ("[mpc]", "Hq = 3", "mpc.Hq"),
    ("[grid]", "kz = [1.0, 2.0]", "grid.kz"),
])
def test_unknown_spec_key_raises(tmp_path, where, line, key):
    text = _spec_text()
    text = line + "\n" + text if where == "top" else text.replace(where, where + "\n" + line, 1)
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ValueError, match=key.replace(".", r"\.")):
        rp.load_spec(path)


@pytest.mark.parametrize("old, new, key", [
    ("Hp = 14", "Hp = 0", "mpc.Hp"),
    ('task = "position"', 'task = "torque"', "task"),
    ('controllers = ["mpc", "pid"]', 'controllers = ["mpc"]', "controllers"),
    ("duration = 1.5 ", 'duration = "long" ', "duration"),
    ("counts_per_rev = 8192", "", "counts_per_rev"),
])
def test_bad_spec_value_raises(tmp_path, old, new, key):
    text = _spec_text()
    assert old in text
    path = tmp_path / "bad.toml"
    path.write_text(text.replace(old, new, 1))
    with pytest.raises(ValueError, match=key):
        rp.load_spec(path)


def test_load_specs_missing_file(tmp_path):
    shutil.copy(rp.DEFAULT_SPECS_DIR / "fig2_pendulum.toml", tmp_path)
    with pytest.raises(FileNotFoundError, match="fig4_robot_velocity"):
        rp.load_specs(tmp_path)


def test_gains_file_tolerant_reader(tmp_path):
    path = tmp_path / "g.toml"
    path.write_text('[meta]\nnote = "x"\n[pid]\nkp = [1, 2, 3, 4, 5, 6]\nki = 10.0\nkd = 0.5\n'
                    'extra = "ignored"\nderivative = "error"\n')
    gains, modes = rp.load_gains_file(path, 6)
    np.testing.assert_array_equal(gains["kp"], [1, 2, 3, 4, 5, 6])
    np.testing.assert_array_equal(gains["ki"], np.full(6, 10.0))
    np.testing.assert_array_equal(gains["tau_f"], np.zeros(6))
    assert modes == {"derivative": "error"}
    for bad, key in (("[pid]\nkp = 1.0\nki = 1.0\n", "pid.kd"),
                     ("[pid]\nkp = [1.0, 2.0]\nki = 1.0\nkd = 0.0\n", "pid.kp"),
                     ("[pid]\nkp = -1.0\nki = 1.0\nkd = 0.0\n", "pid.kp"),
                     ("[gains]\nkp = 1.0\n", "pid")):
        path.write_text(bad)
        with pytest.raises(ValueError, match=key.replace(".", r"\.")):
            rp.load_gains_file(path, 6)


def test_grid_axes_same_shape_for_refinement():
    grid = rp.GridSpec((1.0, 100.0), (10.0, 1e4), (1e-3, 0.1), points=5)
    coarse = rp.grid_axes(grid, 5)
    np.testing.assert_allclose(coarse[0], [1, 10**0.5, 10, 10**1.5, 100])
    assert coarse[2][0] == 0.0 and len(coarse[2]) == 6
    fine = rp.grid_axes(grid, 5, center=(10.0, 100.0, 0.0))
    assert [len(a) for a in fine] == [len(a) for a in coarse]
    np.testing.assert_allclose(fine[0][[0, 2, 4]], [10 / 10**0.5, 10, 10 * 10**0.5])
    np.testing.assert_array_equal(fine[2], coarse[2])  # kd centre 0 keeps the coarse values


def test_gravity_error_fit_recovers_a_sinusoid():
    t = np.arange(0, 10, 2e-3)
    steps = np.array([2.0, 6.0, 10.0, 4.0, -3.0])
    idx = np.minimum((t // 2).astype(int), 4)
    theta = np.cumsum(steps[idx]) * 2e-3
    offsets = np.array([0.1, -0.2, 0.05, 0.0, 0.3])
    err = 0.25 * np.sin(theta + 0.4) + offsets[idx]
    ref = steps[idx]
    traces = ro.Traces(t, (ref + err)[:, None], ref[:, None], theta[:, None],
                       np.zeros((len(t), 1)), np.zeros((len(t), 6)))
    fit = rp.gravity_error_fit(traces, steps, 2.0, 0.5)
    assert fit["amplitude"] == pytest.approx(0.25, rel=1e-6)
    assert fit["residual_rms"] < 1e-8


def test_cli_arguments():
    parser = rp.add_reproduce_arguments(argparse.ArgumentParser())
    args = parser.parse_args([])
    assert args.out == "results/paper" and not args.quick and args.gains == "auto"
    args = parser.parse_args(["--quick", "--out", "x", "--gains", "grid"])
    assert args.quick and args.out == "x" and args.gains == "grid"
