"""The stability map over variations of the plant (issue 12, item 7), float64.

A plant-side axis (payload.mass, plant.<field>) changes the truth, so the
operating point changes with it: the hold current carries the payload's
weight. The robot cases here run the PID (its loop compiles fastest) on a
2 x 2 grid of payload x pulley inertia; the MPC under an unmodelled payload
(a hold that is not at the nominal start) is opt-in with JAXMPC_SLOW=1.

The independent reference is the nonlinear closed loop itself: `validate`
with a kicked hold (`ValidationConfig.kick`) runs `rollout.rollout` from a
1e-8 m offset of the platform and `growth_rate` reads the per-step growth of
its free response, to be set beside the linearisation's rho.
"""

import dataclasses
import os
import re
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from jaxmpc import rollout as ro
from jaxmpc import stability as st
from jaxmpc import variants
from jaxmpc.io.gains import read_gains

ROOT = Path(__file__).resolve().parents[1]
# The PID cases pin their own gains (the second search's position PID, rho 0.9945 at its
# tuning variants): what they test is the map and the growth estimator, not whichever file
# ships. The shipped PID of the float64 search (kp 166) grows at rho 1.22 on the -50 %
# pulleys, too fast for the estimator's block fit before the current limit (NaN there).
PID_TEST_GAINS = """[pid]
kp = 140.76345526595398
ki = 5044.938841614475
kd = 1.0627936517937018
tau_f = 0.0001163801643680749
kb = 0.0
derivative = "error"
anti_windup = "clamp"
"""
MPC_GAINS = ROOT / "sweeps" / "paper" / "tuned_mpc_robot_position.toml"
PLANT_SPEC = ROOT / "sweeps" / "stability_robot_plant.toml"

slow = pytest.mark.skipif(not os.environ.get("JAXMPC_SLOW"),
                          reason="robot MPC with Newton: ~60-120 s of CPU compile; set JAXMPC_SLOW=1")

# The PID holds with its integrator preloaded with the truth's holding current,
# so its nominal point is an exact fixed point whatever the payload: rounding
# of float64 states of order 10..100 (measured <= 7e-12).
FIXED_POINT_TOL = 1e-9  # [tangent units]
# u_margin against the independently computed holding current: both are the
# same float64 bias(.) / K_m up to the rounding of one controller step.
CURRENT_TOL = 1e-9  # [A]
# The kick: 1e-8 m of platform offset is ~1e-6 rad on the joints, 7 decades
# above the float64 rounding of the joint angles (~1e-14 rad) and 4 below the
# current limit (~1e-2 rad of error), so the free response is linear.
KICK = 1e-8  # [m]
# growth_rate against rho. The estimator fits block maxima of an oscillating
# response: the envelope of a mode at f_osc ripples within a block, the
# subdominant modes still contribute early in the window, and the unstable
# 119 Hz variants (pulley inertia -50 %) offer only ~60 steps before the
# window's top. Measured on these four variants: |growth - rho| <= 2.1e-4 for
# rho 0.990 and 1.004 (10-16 Hz, long fits) and <= 1.0e-2 for rho 1.17; the
# bound is twice the worst, and the closest variants are > 4e-3 from 1.
GROWTH_ATOL = 0.02
GROWTH_SIDE_MARGIN = 4e-3  # the closest variant's |rho - 1| is above this
# The MPC without payload: a 12 Hz dominant mode, a long fit; measured
# |growth - rho| <= 8e-4 over the shipped plant map's 49 such variants.
MPC_GROWTH_ATOL = 2e-3
# Newton's fixed point of the loaded MPC hold in float64: measured <= 3e-11.
NEWTON_TOL = 1e-9  # [tangent units]
# growth_rate on a synthetic lambda^k cos(2 pi f k): a block's maximum sits
# up to a factor cos(pi f) below the envelope (a sample half a step off the
# peak), a log ripple that the fit spreads over its span. Long fits (|lambda|
# near 1) err by < 1e-4; the short ones, 0.9 (f = 0.11) and 1.17 (f = 0.24,
# three blocks before the window's top), by 2.6e-3 and 4.9e-3 (measured).
ENVELOPE_ATOL = 1e-2


def _spec_file(tmp, controllers=("pid",), grid=None):
    grid = grid or {"payload.mass": [0.0, 1.0], "plant.pulley_inertia": [-0.5, 1.0]}
    rows = "\n".join(f'"{k}" = {v}' for k, v in grid.items())
    pid_gains = tmp / "pid_gains.toml"
    pid_gains.write_text(PID_TEST_GAINS)
    text = ('[sweep]\nname = "plant_tiny"\nplant = "cable_robot"\ntask = "position"\n'
            f'duration = 1.2\ncontrollers = {list(controllers)!r}\nchunk_size = 8\n'
            f'[grid]\n{rows}\n[pid]\ngains_file = "{pid_gains}"\n'
            f'[mpc]\ngains_file = "{MPC_GAINS}"\n').replace("'", '"')
    path = tmp / "plant_tiny.toml"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def pid_map(tmp_path_factory):
    """The PID's map and its kicked-hold validation on payload x pulley inertia."""
    spec, _ = st.load_stability_spec(_spec_file(tmp_path_factory.mktemp("plant")))
    df = st.stability_map(spec)[0]
    vcfg = st.ValidationConfig(duration=2.0, noise_std=0.0, quantize=(False,), kick=KICK)
    obs = st.validate(spec, vcfg=vcfg)[0]
    merged = obs.merge(df[["variant", "controller", "rho", "residual", "u_margin"]],
                       on=["variant", "controller"])
    return spec, df, merged


def _row(df, payload, pulley):
    return df[(df["payload.mass"] == payload) & (df["plant.pulley_inertia"] == pulley)].iloc[0]


def test_pid_map_varies_over_plant_axes_at_the_varied_hold(pid_map):
    """The PID has no model, yet its map is not flat over the plant: the
    pulley inertia moves rho by more than 0.1 and the payload by more than
    1e-3 (here from 0.990 to 1.004: the payload destabilises the heavy-pulley
    hold). Each variant is linearised at its own hold: an exact fixed point,
    with the current of the varied truth (payload included)."""
    _, df, _ = pid_map
    assert df["rho"].nunique() == 4
    assert abs(_row(df, 0.0, -0.5)["rho"] - _row(df, 0.0, 1.0)["rho"]) > 0.1
    assert abs(_row(df, 1.0, 1.0)["rho"] - _row(df, 0.0, 1.0)["rho"]) > 1e-3
    assert df["residual"].max() < FIXED_POINT_TOL
    lcfg = ro.LoopConfig(plant="cable_robot", task="position", controller="pid", quantize=False)
    base = ro.default_scenario(lcfg)
    for payload in (0.0, 1.0):
        sc = variants.apply("cable_robot", base, {"payload.mass": payload})
        u_hold = np.asarray(ro.holding_current(lcfg, sc.plant, sc.reference))
        expected = float(sc.model.current_limit) - np.max(np.abs(u_hold))
        for pulley in (-0.5, 1.0):
            assert _row(df, payload, pulley)["u_margin"] == pytest.approx(expected,
                                                                          abs=CURRENT_TOL)
    # 1 kg more on the platform needs more current to hold
    assert _row(df, 1.0, 1.0)["u_margin"] < _row(df, 0.0, 1.0)["u_margin"] - 0.5


def test_linearised_rho_matches_the_growth_of_a_kicked_nonlinear_hold(pid_map):
    """`validate` with a kick: the nonlinear rollout's free response grows or
    decays at the linearisation's rho, on either side of 1."""
    _, _, merged = pid_map
    assert np.all(np.isfinite(merged["growth"]))
    assert np.all(np.abs(merged["rho"] - 1.0) > GROWTH_SIDE_MARGIN)
    diff = np.abs(merged["growth"] - merged["rho"])
    assert np.all(diff <= GROWTH_ATOL), merged[["payload.mass", "plant.pulley_inertia", "rho",
                                                "growth"]]
    assert np.all((merged["growth"] > 1) == (merged["rho"] > 1))
    assert (merged["rho"] > 1).sum() == 3 and (merged["rho"] < 1).sum() == 1
    table = st.growth_table(merged)
    assert table["other_side"].sum() == 0 and table["n"].sum() == 4


def test_growth_rate_reads_a_known_envelope():
    """A decaying and a growing oscillation plus an offset: the fit returns
    |lambda| (the offset drops out of the differences)."""
    k = np.arange(1000.0)
    for lam, f in ((0.99, 0.03), (1.02, 0.2), (0.9, 0.11), (1.17, 0.24)):
        y = 40.0 + 1e-6 * lam ** k * np.cos(2 * np.pi * f * k + 0.3)
        g = float(st.growth_rate(jnp.asarray(np.stack([y, 0.5 * y], axis=1))))
        assert g == pytest.approx(lam, abs=ENVELOPE_ATOL), (lam, f, g)
    assert np.isnan(float(st.growth_rate(jnp.full((100, 2), 3.0))))  # no response at all


def test_kick_is_refused_where_it_has_no_meaning():
    with pytest.raises(ValueError, match="kick"):
        st.ValidationConfig(mode="trajectory", kick=1e-8)
    with pytest.raises(ValueError, match="kick"):
        st.ValidationConfig(kick=-1.0)
    cfg = ro.LoopConfig(plant="pendulum", task="velocity")
    with pytest.raises(ValueError, match="kick"):
        st.hold_reference(cfg, ro.default_scenario(cfg).reference, st.StabilityConfig(), 1e-3)


def test_shipped_plant_spec_parses_and_has_the_documented_size():
    spec, given = st.load_stability_spec(PLANT_SPEC)
    assert spec.controllers == ("mpc", "pid")
    assert set(spec.grid) == {"payload.mass", "plant.pulley_inertia", "plant.viscous_friction"}
    assert all(not a.startswith("model.") for a in list(spec.grid) + list(spec.random))
    assert spec.n_variants == 245  # per controller; the brief's ceiling is 300
    header = PLANT_SPEC.read_text().split("[sweep]")[0]
    assert re.search(r"= 245 variants per\s*#?\s*controller", header)
    assert "jaxmpc stability sweeps/stability_robot_plant.toml" in header
    assert given == {"fixed_point": "newton", "fast_compile": True}
    shipped = read_gains(ROOT / "sweeps" / "paper" / "tuned_mpc_robot_position.toml", 6,
                         ignore_unknown=True).mpc
    assert {k: spec.mpc.mpc[k] for k in ("Hp", "Hc", "reference")} == {
        k: shipped[k] for k in ("Hp", "Hc", "reference")}  # the shipped MPC, whatever it is
    assert spec.pid.metadata["gains_file"].endswith("paper/tuned_pid_robot_position.toml")
    known = [v for k, v in spec.grid.items() if k == "payload.known"]
    assert not known  # the payload is unknown to the model (payload.known = 0)
    assert min(spec.grid["payload.mass"]) == 0.0 and max(spec.grid["payload.mass"]) == 1.0


@slow
def test_mpc_under_an_unmodelled_payload_is_linearised_at_its_offset_hold(tmp_path):
    """Position MPC (H_p = 9, preview) holding 1 kg it does not model: the
    nominal start is not a fixed point (the model's gravity is short by m g);
    Newton finds the offset hold and rho barely moves. Without the payload the
    kicked rollout decays at rho. With it, the run sags 0.043 rad to the offset
    hold and that sag, not the 1e-8 m kick, is what decays: it excites mostly
    the second mode (measured: growth 0.931 against |lambda_2| 0.930 and rho
    0.947), so there the check is only that it decays no slower than rho."""
    spec, _ = st.load_stability_spec(_spec_file(
        tmp_path, ("mpc",), {"payload.mass": [0.0, 1.0], "plant.pulley_inertia": [0.0]}))
    fast = st.StabilityConfig(fast_compile=True)  # see StabilityConfig.fast_compile
    nominal = st.stability_map(spec, fast)[0]
    newton = st.stability_map(spec, dataclasses.replace(fast, fixed_point="newton"))[0]
    loaded = (newton["payload.mass"] == 1.0).to_numpy()
    assert nominal["residual"][loaded].iloc[0] > 0.1
    assert newton["residual"].max() < NEWTON_TOL
    assert newton["offset"][loaded].iloc[0] > 0.01  # rad: the unmodelled load's sag
    np.testing.assert_allclose(newton["rho"], nominal["rho"], atol=1e-4)
    obs = st.validate(spec, fast, st.ValidationConfig(duration=2.0, noise_std=0.0,
                                                      quantize=(False,), kick=KICK))[0]
    merged = obs.merge(newton[["variant", "rho"]], on="variant")
    free = merged[merged["payload.mass"] == 0.0].iloc[0]
    sag = merged[merged["payload.mass"] == 1.0].iloc[0]
    assert abs(free["growth"] - free["rho"]) <= MPC_GROWTH_ATOL
    assert sag["growth"] <= sag["rho"] + MPC_GROWTH_ATOL
