"""`LoopConfig.sensor_noise`: a loop without noise skips the per-step PRNG split and
draw, changes nothing else, and no command can switch off noise its variants ask for."""

import textwrap

import jax
import numpy as np
import pytest

from jaxmpc import rollout as ro
from jaxmpc import sweep, tuning, variants

NOISE = 1e-3  # rad: about 1.3 encoder counts of the robot, enough to move every metric


def _metrics(cfg, sc):
    return jax.jit(ro.rollout, static_argnums=0)(cfg, sc)


@pytest.mark.parametrize("plant,task,controller", [
    ("cable_robot", "position", "mpc"), ("pendulum", "velocity", "pid")])
def test_no_noise_draws_change_nothing_at_zero_noise(plant, task, controller):
    cfg = ro.LoopConfig(plant=plant, task=task, controller=controller, duration=0.2)
    sc = ro.default_scenario(cfg)
    with_draws = _metrics(cfg, sc)
    without = _metrics(cfg.replace(sensor_noise=False), sc)
    # Exactly equal: noise_std * N(0, 1) = 0 is added either way, nothing else moves.
    for a, b in zip(jax.tree_util.tree_leaves(with_draws), jax.tree_util.tree_leaves(without)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_the_default_loop_still_draws_noise():
    cfg = ro.LoopConfig(plant="cable_robot", task="position", controller="mpc", duration=0.2)
    quiet = _metrics(cfg, ro.default_scenario(cfg))
    noisy = _metrics(cfg, ro.default_scenario(cfg, noise_std=NOISE))
    assert float(noisy.sse) != float(quiet.sse)


def test_has_noise_reads_the_grid_and_the_random_axes():
    assert not variants.VariantSpec("pendulum").has_noise
    assert not variants.VariantSpec("pendulum", {"sensor.noise_std": (0.0,)}).has_noise
    assert variants.VariantSpec("pendulum", {"sensor.noise_std": (0.0, NOISE)}).has_noise
    assert variants.VariantSpec(
        "pendulum", random={"sensor.noise_std": variants.Distribution("uniform", 0.0, NOISE)}
    ).has_noise


SWEEP = """
[sweep]
plant = "pendulum"
task = "velocity"
duration = 0.1
controllers = ["mpc"]
[grid]
"payload.mass" = [0.0]
{noise}
"""


def _sweep_spec(tmp_path, noise: str):
    path = tmp_path / "s.toml"
    path.write_text(textwrap.dedent(SWEEP.format(noise=noise)))
    return sweep.load_spec(path)


def test_a_sweep_draws_noise_exactly_when_its_variants_have_some(tmp_path):
    assert not sweep.loop_config(_sweep_spec(tmp_path, ""), "mpc").sensor_noise
    assert not sweep.loop_config(_sweep_spec(tmp_path, '"sensor.noise_std" = [0.0]'),
                                 "mpc").sensor_noise
    assert sweep.loop_config(_sweep_spec(tmp_path, f'"sensor.noise_std" = [0.0, {NOISE}]'),
                             "mpc").sensor_noise


def test_noise_the_variants_ask_for_is_never_skipped(tmp_path):
    spec = _sweep_spec(tmp_path, f'"sensor.noise_std" = [{NOISE}]')
    cfg = sweep.loop_config(spec, "mpc", sensor_noise=False)
    values = {k: np.asarray(v[0]) for k, v in sweep.variant_table(spec).items()}
    with pytest.raises(ValueError, match="sensor_noise: got False"):
        sweep.build_scenario(spec, cfg, sweep.base_scenario(spec, cfg), values)

    quiet = ro.LoopConfig(plant="pendulum", task="velocity", sensor_noise=False)
    with pytest.raises(ValueError, match="sensor_noise: got False"):
        tuning.make_variants(quiet, noise_std=NOISE)
    with pytest.raises(ValueError, match="sensor_noise: got False"):  # a noisy base
        tuning.make_variants(quiet, base=ro.default_scenario(quiet, noise_std=NOISE))
    tuning.make_variants(quiet)  # no noise anywhere: accepted
