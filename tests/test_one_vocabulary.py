"""Defined once: a payload is the same plant in every command, and a gains file
round-trips all of its fields through every reader (modes included)."""

import dataclasses
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmpc import reproduce, rollout, stability, sweep, tuning, variants
from jaxmpc.io.gains import Gains, read_gains, write_gains

PAYLOAD = 0.05  # kg
INERTIA = 2e-5  # kg m^2


def _expected_pendulum(p):
    """The documented meaning, by hand: a point payload at the tip (plus its own
    inertia about its centre)."""
    L, m = float(p.tip_distance), float(p.mass)
    return dict(mass=m + PAYLOAD, com_distance=(m * float(p.com_distance) + PAYLOAD * L) / (m + PAYLOAD),
                inertia_pivot=float(p.inertia_pivot) + INERTIA + PAYLOAD * L * L)


def _expected_robot(p):
    return dict(mass=float(p.mass) + PAYLOAD, inertia_diag=np.asarray(p.inertia_diag) + INERTIA)


def _check(params, expected):
    for name, value in expected.items():
        np.testing.assert_allclose(np.asarray(getattr(params, name)), value, rtol=1e-14)


SWEEP = """
[sweep]
plant = "{plant}"
task = "{task}"
duration = 0.1
controllers = ["mpc"]
[grid]
"payload.mass" = [{m}]
"payload.inertia" = [{i}]
"""


def _sweep_scenario(tmp_path, plant, task):
    path = tmp_path / f"{plant}.toml"
    path.write_text(SWEEP.format(plant=plant, task=task, m=PAYLOAD, i=INERTIA))
    spec = sweep.load_spec(path)
    cfg = sweep.loop_config(spec, "mpc")
    values = {k: jnp.asarray(v[0]) for k, v in sweep.variant_table(spec).items()}
    return spec, cfg, sweep.build_scenario(spec, cfg, sweep.base_scenario(spec, cfg), values)


@pytest.mark.parametrize("plant,task,expected", [
    ("pendulum", "velocity", _expected_pendulum), ("cable_robot", "position", _expected_robot)])
def test_a_payload_is_one_plant_in_sweep_tune_and_reproduce(tmp_path, plant, task, expected):
    nominal = rollout.default_scenario(rollout.LoopConfig(plant=plant, task=task)).plant
    want = expected(nominal)
    _, cfg, sc = _sweep_scenario(tmp_path, plant, task)
    _check(sc.plant, want)
    _check(sc.model, {k: getattr(nominal, k) for k in want})  # payload.known = 0

    # Tuning variants: the Python convenience and a spec's [variants] table.
    batch, rows = tuning.make_variants(cfg, payloads=[PAYLOAD])
    one = jax.tree_util.tree_map(lambda x: x[0], batch)
    _check(variants.with_payload(plant, nominal, PAYLOAD, INERTIA), want)
    np.testing.assert_allclose(float(one.plant.mass), want["mass"], rtol=1e-14)
    tune_spec = tmp_path / "tune.toml"
    tune_spec.write_text(textwrap.dedent(f"""
        [tune]
        plant = "{plant}"
        task = "{task}"
        duration = 0.1
        [variants.grid]
        "payload.mass" = [{PAYLOAD}]
        "payload.inertia" = [{INERTIA}]
        """))
    spec = tuning.load_spec(tune_spec)
    tb, _ = tuning.variants_from_spec(spec.cfg, spec.variants)
    _check(jax.tree_util.tree_map(lambda x: x[0], tb).plant, want)

    # The paper reproduction's [variant] table runs the same plant.
    exp = reproduce.load_spec(reproduce.DEFAULT_SPECS_DIR / (
        "fig2_pendulum.toml" if plant == "pendulum" else "fig5_robot_position.toml"))
    exp = dataclasses.replace(exp, variant={"payload.mass": PAYLOAD, "payload.inertia": INERTIA})
    rcfg = reproduce.loop_config(exp, "mpc", exp.duration)
    _check(reproduce.scenario(exp, rcfg).plant, want)


def test_a_payload_is_one_plant_in_the_stability_map(tmp_path):
    spec, cfg, sc = _sweep_scenario(tmp_path, "pendulum", "velocity")
    df, _ = stability.stability_map(spec)
    rho_direct, _ = stability.spectral_radius(
        np.asarray(stability.linearise(cfg.replace(quantize=False), sc).J)[None],
        stability.StabilityConfig().drop_for(cfg))
    np.testing.assert_allclose(df["rho"].to_numpy(), rho_direct, rtol=1e-10)


FULL = Gains(
    pid={"kp": np.array([1.5] * 6), "ki": np.arange(1.0, 7.0), "kd": np.full(6, 0.25),
         "tau_f": np.full(6, 3e-3), "kb": np.full(6, 7.0)},
    derivative="error", anti_windup="back_calculation",
    mpc={"Hp": 9.0, "Hp_real": 8.7, "lam": 1e-4, "Hc": 2, "reference": "preview",
         "disturbance": "parallel"},
    metadata={"plant": "cable_robot", "loss": 1.25, "rho": 0.97})


def _same(g: Gains, h: Gains):
    for k in FULL.pid:
        np.testing.assert_array_equal(g.pid[k], h.pid[k])
    assert (g.derivative, g.anti_windup) == (h.derivative, h.anti_windup)
    assert g.mpc == h.mpc


def test_a_gains_file_round_trips_through_every_reader(tmp_path):
    path = write_gains(tmp_path / "gains.toml", FULL)
    back = read_gains(path, 6)
    _same(back, FULL)
    assert back.metadata == FULL.metadata

    # Sweep and stability specs: [pid] and [mpc] gains_file; the modes fix the loop.
    spec_path = tmp_path / "sweep.toml"
    spec_path.write_text(textwrap.dedent("""
        [sweep]
        plant = "cable_robot"
        task = "position"
        duration = 0.1
        [pid]
        gains_file = "gains.toml"
        [mpc]
        gains_file = "gains.toml"
        """))
    for spec in (sweep.load_spec(spec_path), stability.load_stability_spec(spec_path)[0]):
        _same(spec.pid, FULL)
        _same(spec.mpc, FULL)
        assert spec.loop == {"derivative": "error", "anti_windup": "back_calculation", "Hc": 2,
                             "reference": "preview", "disturbance": "parallel"}
        cfg = sweep.loop_config(spec, "pid")
        assert (cfg.derivative, cfg.anti_windup, cfg.Hc, cfg.reference) == (
            "error", "back_calculation", 2, "preview")
        base = sweep.base_scenario(spec, cfg)
        np.testing.assert_array_equal(np.asarray(base.pid.kb), FULL.pid["kb"])
        assert float(base.mpc.Hp) == 9.0 and float(base.mpc.lam[0, 0]) == pytest.approx(1e-4)
    # A [loop] that contradicts the file's modes is refused, naming the field.
    spec_path.write_text(spec_path.read_text() + '[loop]\nderivative = "measurement"\n')
    with pytest.raises(ValueError, match="loop.derivative"):
        sweep.load_spec(spec_path)

    # Tuning: the starting point carries its modes into the tuned loop.
    tune_path = tmp_path / "tune.toml"
    tune_path.write_text(textwrap.dedent("""
        [tune]
        plant = "cable_robot"
        task = "position"
        duration = 0.1
        [parameters]
        initial = "gains.toml"
        """))
    spec = tuning.load_spec(tune_path)
    _same(spec.initial, FULL)
    assert (spec.cfg.derivative, spec.cfg.anti_windup) == ("error", "back_calculation")

    # The paper reproduction reads the same fields.
    gains, modes = reproduce.load_gains_file(path, 6)
    for k in FULL.pid:
        np.testing.assert_array_equal(gains[k], FULL.pid[k])
    assert modes == {"derivative": "error", "anti_windup": "back_calculation"}
