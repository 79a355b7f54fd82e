"""Gradient-based autotuning (jaxmpc.tuning).

Everything runs on the pendulum with short (0.5 s) rollouts so that the
compiles stay small: the robot's gradient alone takes ~50 s to compile on
two CPU cores (benchmarks/tune_vs_derivative_free.py exercises the robot).
Float64 comes from conftest.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmpc import pendulum, pid, rollout as R, tuning

# Central differences in float64 with step H: truncation error ~ H^2 |L'''| and
# round-off ~ eps |L| / H, both below 1e-8 relative for these O(1..100) losses
# on a smooth (quantize=False, unsaturated) loop; 1e-6 leaves a wide margin
# while still catching any wrong chain rule (those are O(1) errors).
FD_STEP = 1e-5
FD_RTOL = 1e-6

DURATION = 0.5


def _small_experiment():
    """Two gentle velocity steps (0.5 then 1 rad/s, 0.25 s each): the PID's
    current stays well inside its 5 A limit, so the loss is smooth."""
    e = pendulum.default_experiment()
    return e.__class__(horizon_velocity=e.horizon_velocity,
                       velocity_steps=jnp.asarray([0.5, 1.0], e.velocity_steps.dtype),
                       step_duration=jnp.asarray(0.25, e.step_duration.dtype))


def test_gradient_matches_central_differences():
    cfg = R.LoopConfig(plant="pendulum", task="position", controller="pid", duration=DURATION,
                       quantize=False)
    base = R.default_scenario(cfg)._replace(reference=_small_experiment())
    batch, _ = tuning.make_variants(cfg, payloads=[0.0, 0.05], base=base)
    layout = tuning.Layout(("kp", "ki", "kd", "tau_f"), True, 1)
    weights = tuning.LossWeights(sse=1e3, current=1e-2, du=1e-2)
    setup = tuning.Setup(cfg.replace(checkpoint=True), layout, weights,
                          tuning.Objective("cvar", 0.75), tuning.OptimizerSpec())
    theta = tuning.initial_parameters(layout, base.pid, 4.0, cfg.Ts)
    args = (batch, base.pid, base.mpc.Hp)

    # Unsaturated and alive: the smooth regime the tolerance assumes.
    runs = jax.jit(jax.vmap(lambda sc: R.rollout(cfg.replace(traces=True), sc)))(batch)
    assert not np.any(runs.diverged)
    assert float(jnp.max(jnp.abs(runs.traces.u))) < 0.5 * float(base.model.current_limit)

    value_and_grad = jax.jit(lambda th, b: tuning.objective_and_grad(setup, th, b, *args[1:]))
    value, grad, aux = value_and_grad(theta, batch)
    assert not np.any(aux["dropped"])
    flat, unravel = jax.flatten_util.ravel_pytree(theta)
    eye = np.eye(flat.size)
    probes = jnp.asarray(np.concatenate([flat + FD_STEP * eye, flat - FD_STEP * eye, flat[None]]))
    values = jax.jit(jax.vmap(lambda p: tuning.objective_value(setup, unravel(p), *args)))(probes)
    fd = (values[: flat.size] - values[flat.size:-1]) / (2 * FD_STEP)
    g = jax.flatten_util.ravel_pytree(grad)[0]
    assert np.all(np.abs(np.asarray(g)) > 0)
    np.testing.assert_allclose(g, fd, rtol=FD_RTOL, atol=FD_RTOL * float(jnp.max(jnp.abs(fd))))
    assert np.isclose(float(value), float(values[-1]), rtol=1e-12)

    # A variant whose state goes non-finite (an infinite torque constant): it is
    # flagged diverged and scores a large finite loss, and it adds no gradient
    # (its NaN gradient is dropped); the healthy variant's gradient remains.
    broken = batch._replace(plant=dataclasses.replace(
        batch.plant, torque_constant=batch.plant.torque_constant.at[1].set(jnp.inf)))
    value, grad, aux = value_and_grad(theta, broken)
    assert np.array_equal(np.asarray(aux["diverged"]), [False, True])
    assert np.isfinite(float(value)) and float(value) >= weights.penalty(cfg) / 1.5
    leaves = jax.tree_util.tree_leaves(grad)
    assert all(np.all(np.isfinite(x)) for x in leaves) and any(np.any(x != 0) for x in leaves)


SPEC = """
[tune]
plant = "pendulum"
task = "velocity"
controller = "pid"
duration = 0.5
quantize = true
dtype = "float64"
install = "gains/tuned.toml"

[parameters]
tune = ["kp", "ki"]
per_joint = true

[loss]
sse = 1.0

[objective]
kind = "mean"

[variants]
seed = 0
[variants.grid]
"payload.mass" = [0.0, 0.05]

[holdout]
seed = 1
[holdout.grid]
"payload.mass" = [0.025]

[optimizer]
name = "adam"
learning_rate = 0.1
clip_norm = 1.0
steps = 12
starts = 3
spread = 0.3
seed = 0
"""


@pytest.fixture(scope="module")
def spec_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("tune")
    spec = root / "tune.toml"
    spec.write_text(SPEC)
    summary = tuning.run_tune_spec(spec, root / "out", verbose=False, install=True)
    return spec, root, summary


def test_tuning_reduces_loss_and_is_reproducible(spec_run):
    spec, root, summary = spec_run
    assert summary["final_loss"] < 0.95 * summary["initial_loss"]

    # The Python API with the spec's settings reproduces the spec run bit for bit, twice.
    cfg = R.LoopConfig(plant="pendulum", task="velocity", controller="pid", duration=DURATION)
    batch, _ = tuning.make_variants(cfg, payloads=[0.0, 0.05], seed=0)
    kwargs = dict(tunable=("kp", "ki"), learning_rate=0.1, steps=12, starts=3, spread=0.3, seed=0)
    a = tuning.tune(cfg, batch, **kwargs)
    b = tuning.tune(cfg, batch, **kwargs)
    np.testing.assert_array_equal(a.history, b.history)
    for ga, gb in zip(a.gains, b.gains):
        np.testing.assert_array_equal(ga, gb)
    assert a.loss == summary["final_loss"]
    np.testing.assert_array_equal(a.gains.kp, summary["gains"]["kp"])
    assert a.loss <= np.min(a.history) and a.loss == np.min(a.final_losses)
    assert a.history.shape == (13, 3) and a.skipped_steps.shape == (3,)
    assert a.history[0, 0] == a.initial_loss  # start 0 is the starting gains exactly

    # Outputs: the gains TOML (sweep specs read it back), the loss curve, the held-out table.
    gains = tuning.load_gains(root / "gains" / "tuned.toml", n_joints=1)
    np.testing.assert_array_equal(gains.pid["kp"], a.gains.kp)
    assert gains.metadata["plant"] == "pendulum" and gains.metadata["seed"] == 0
    assert gains.derivative == "measurement" and gains.anti_windup == "clamp"
    # ... and so do the sweep specs' `[pid] gains_file` (the one reader, modes included).
    from jaxmpc import sweep

    (root / "sweep.toml").write_text('[sweep]\nplant = "pendulum"\ntask = "velocity"\n'
                                     'duration = 0.5\n[pid]\ngains_file = "gains/tuned.toml"\n')
    parsed = sweep.load_spec(root / "sweep.toml")
    np.testing.assert_array_equal(parsed.pid.pid["ki"], a.gains.ki)
    assert parsed.loop["derivative"] == "measurement" and parsed.loop["anti_windup"] == "clamp"
    assert Path(summary["loss_curve"]).read_bytes()[:4] == b"\x89PNG"
    held = [r for r in summary["rows"] if r["set"] == "holdout"]
    assert len(held) == 1 and held[0]["payload.mass"] == 0.025
    assert held[0]["loss_tuned"] < held[0]["loss_start"]

    # Same spec again: cached; the CLI helpers parse and run it.
    parser = argparse.ArgumentParser()
    tuning.add_tune_arguments(parser)
    args = parser.parse_args([str(spec), "--out", str(root / "out"), "--quiet"])
    assert tuning.main_tune(args) == 0
    assert json.loads((root / "out" / "summary.json").read_text())["final_loss"] == a.loss


def _bad(text: str, pattern: str, repl: str) -> str:
    assert text.count(pattern) == 1, pattern
    return text.replace(pattern, repl)


@pytest.mark.parametrize("pattern, repl, field", [
    ('task = "velocity"', 'task = "torque"', "tune.task"),
    ('duration = 0.5', 'duration = -1.0', "tune.duration"),
    ('duration = 0.5', 'duration = "long"', "tune.duration"),
    ('quantize = true', 'quantize = 1', "tune.quantize"),
    ('per_joint = true', 'per_joint = true\nshared = false', "parameters.shared"),
    ('tune = ["kp", "ki"]', 'tune = ["kp", "gain"]', "parameters.tune"),
    ('tune = ["kp", "ki"]', 'tune = ["kp", "hp"]', "parameters.tune"),
    ('kind = "mean"', 'kind = "cvar"\nalpha = 1.5', "objective.alpha"),
    ('"payload.mass" = [0.0, 0.05]', '"payload.mass" = [0.0, -0.05]', "variants.grid.payload.mass"),
    ('"payload.mass" = [0.0, 0.05]', '"payload.masss" = [0.0]', "variants.grid.payload.masss"),
    ('name = "adam"', 'name = "adamm"', "optimizer.name"),
    ('learning_rate = 0.1', 'learning_rate = 0', "optimizer.learning_rate"),
    ('steps = 12', 'steps = 12.5', "optimizer.steps"),
    ('starts = 3', 'starts = true', "optimizer.starts"),
    ('seed = 0\n"""', 'seed = 0\nfoo = 1\n"""', "optimizer.foo"),
    ('[loss]', '[losss]', "losss"),
    ('per_joint = true', 'per_joint = true\ninitial = "missing.toml"', "parameters.initial"),
    ('clip_norm = 1.0', 'clip_norm = 1.0\nschedule = "linear"', "optimizer.schedule"),
    ('clip_norm = 1.0', 'clip_norm = 1.0\noptions = {beta = 0.9}', "optimizer.options.beta"),
])
def test_bad_spec_field_raises_naming_it(tmp_path, pattern, repl, field):
    spec = tmp_path / "bad.toml"
    spec.write_text(_bad(SPEC + '"""', pattern, repl).rstrip('"'))
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        tuning.load_spec(spec)


def test_good_spec_validates(tmp_path):
    spec = tmp_path / "good.toml"
    spec.write_text(SPEC)
    values = tuning.load_spec(spec).values
    assert values["holdout"]["samples"] == 1 and values["loss"]["current"] == 0.0


def test_real_horizon_gradient_and_integer_sweep():
    # Encoder noise (2e-4 rad) makes short horizons noisy and long ones slow:
    # the best integer H_p is interior (5 here), not at a bound.
    cfg = R.LoopConfig(plant="pendulum", task="velocity", controller="mpc", duration=DURATION)
    batch, _ = tuning.make_variants(cfg, payloads=[0.0, 0.05], noise_std=2e-4, seed=0)
    base = jax.tree_util.tree_map(lambda x: x[0], batch)
    layout = tuning.Layout(("hp",), True, 1)
    setup = tuning.Setup(cfg.replace(checkpoint=True), layout, tuning.LossWeights(),
                          tuning.Objective(), tuning.OptimizerSpec())
    thetas = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *(
        tuning.initial_parameters(layout, base.pid, hp, cfg.Ts) for hp in (2.5, 4.0, 7.3)))
    _, grads, _ = jax.jit(jax.vmap(lambda th: tuning.objective_and_grad(
        setup, th, batch, base.pid, base.mpc.Hp)))(thetas)
    g = np.asarray(grads["log_hp_minus_1"])
    assert np.all(np.isfinite(g)) and np.all(g != 0)
    assert g[0] < 0 < g[2]  # the loss falls towards the interior optimum from both sides

    result = tuning.tune(cfg, batch, steps=30, learning_rate=0.1, hp_check=(1, 12))
    check = result.hp_check
    assert 1 < result.hp_real < 12 and result.loss < result.initial_loss
    assert check["rounded"] == round(result.hp_real)
    # The rounded real optimum is the sweep's best integer, or ties with it.
    assert check["agree"], check
    assert check["rounded_loss"] <= check["best_loss"] * (1 + 1e-3)
    assert result.hp == check["rounded"]


def test_parameterisation_shared_gains_and_zero_floors():
    gains = pid.PIDGains(jnp.asarray([1.0, 4.0]), jnp.asarray([2.0, 8.0]),
                                jnp.zeros(2), jnp.zeros(2), jnp.zeros(2))
    shared = tuning.Layout(("kp", "ki", "kd", "tau_f"), False, 2)
    theta = tuning.initial_parameters(shared, gains, 1.0, 2e-3)
    assert all(v.shape == (1,) for v in theta.values())
    out, _ = tuning.parameters_to_controls(theta, shared, gains, 1.0)
    np.testing.assert_allclose(out.kp, [2.0, 2.0])  # geometric mean, shared by both joints
    np.testing.assert_allclose(out.kd, [2.0 * 2e-3] * 2)  # a zero kd starts at kp Ts
    np.testing.assert_allclose(out.tau_f, [2e-3] * 2)  # a zero tau_f starts at Ts
    per_joint = tuning.Layout(("kp", "hp"), True, 2)
    theta = tuning.initial_parameters(per_joint, gains, 14.0, 2e-3)
    out, hp = tuning.parameters_to_controls(theta, per_joint, gains, 1.0)
    np.testing.assert_allclose(out.kp, [1.0, 4.0])
    np.testing.assert_allclose(out.ki, [2.0, 8.0])  # untuned: the base gains
    np.testing.assert_allclose(hp, 14.0)
