"""The traced-program cache (`jaxmpc.core.cache.exported`): a sweep chunk's program is
traced once over processes, runs bit-identically to the traced one, and is keyed on
what it depends on."""

from pathlib import Path

import jax
import numpy as np
import pytest

from jaxmpc.core import cache
from jaxmpc.sweep import run as R
from jaxmpc import sweep
from specs import TINY_PENDULUM_SPEC

pytest.importorskip("flatbuffers")

SPEC = TINY_PENDULUM_SPEC
CHUNK = 2


@pytest.fixture
def chunk(tmp_path):
    """(spec, cfg, values) of the tiny spec's first chunk."""
    path = tmp_path / "spec.toml"
    path.write_text(SPEC)
    spec = sweep.load_spec(path)
    job = next(R.plan(spec, CHUNK))
    cfg = sweep.loop_config(spec, job.controller, job.static)
    return spec, cfg, R.chunk_values(spec, job.padded(CHUNK))


def _programs(tmp_path):
    return sorted((tmp_path / "exports").glob("*.jaxexport"))


def _exported(tmp_path, spec, cfg, values):
    return cache.exported(R.make_chunk_runner(spec, cfg), (values,), R.program_key(spec, cfg),
                          folder=tmp_path / "exports")


def test_a_stored_program_is_not_traced_again_and_computes_the_same_bits(chunk, tmp_path,
                                                                          monkeypatch):
    spec, cfg, values = chunk
    runner = R.make_chunk_runner(spec, cfg)
    first = _exported(tmp_path, spec, cfg, values)
    assert len(_programs(tmp_path)) == 1

    def no_tracing(*a, **k):
        raise AssertionError("traced again")

    monkeypatch.setattr(jax.export, "export", no_tracing)
    second = _exported(tmp_path, spec, cfg, values)
    for a, b, c in zip(jax.tree_util.tree_leaves(runner(values)),
                       jax.tree_util.tree_leaves(first(values)),
                       jax.tree_util.tree_leaves(second(values))):
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(a, c)


def test_the_key_follows_the_configuration_the_closed_over_values_and_the_arguments(
        chunk, tmp_path):
    import dataclasses

    spec, cfg, values = chunk
    _exported(tmp_path, spec, cfg, values)
    _exported(tmp_path, spec, cfg.replace(traces=True), values)
    _exported(tmp_path, spec, cfg, {k: v[:1] for k, v in values.items()})
    assert len(_programs(tmp_path)) == 3
    reseeded = dataclasses.replace(spec, variants=dataclasses.replace(spec.variants, seed=4))
    assert R.program_key(reseeded, cfg) != R.program_key(spec, cfg)
    # Closed-over values: the PID's gains (starting gains against the shipped file).
    tuned = tmp_path / "tuned.toml"
    gains = Path(__file__).resolve().parents[1] / "sweeps/paper/tuned_pid_pendulum_velocity.toml"
    tuned.write_text(SPEC.replace('["mpc"]', '["pid"]') + f'\n[pid]\ngains_file = "{gains}"\n')
    plain = tmp_path / "plain.toml"
    plain.write_text(SPEC.replace('["mpc"]', '["pid"]'))
    keys = [R.program_key(s, sweep.loop_config(s, "pid", {}))
            for s in (sweep.load_spec(tuned), sweep.load_spec(plain))]
    assert keys[0] != keys[1]


def test_a_corrupt_program_is_traced_anew(chunk, tmp_path):
    spec, cfg, values = chunk
    runner = R.make_chunk_runner(spec, cfg)
    _exported(tmp_path, spec, cfg, values)
    (path,) = _programs(tmp_path)
    path.write_bytes(path.read_bytes()[:100])
    again = _exported(tmp_path, spec, cfg, values)
    np.testing.assert_array_equal(again(values).sse, runner(values).sse)
    assert path.stat().st_size > 100  # rewritten whole


def test_without_the_compile_cache_nothing_is_stored(chunk):
    spec, cfg, values = chunk
    before = jax.config.jax_enable_compilation_cache
    jax.config.update("jax_enable_compilation_cache", False)
    try:
        runner = R.make_chunk_runner(spec, cfg)
        assert cache.exported(runner, (values,), R.program_key(spec, cfg)) is runner
    finally:
        jax.config.update("jax_enable_compilation_cache", before)


def test_the_stability_maps_programs_are_traced_once(tmp_path, monkeypatch):
    """`jaxmpc stability` keeps its linearisation programs traced like a sweep's chunks:
    a second map loads them (no trace) and gives the same rows."""
    from jaxmpc import stability as st

    monkeypatch.setattr(cache, "_export_folder", lambda: tmp_path / "exports")
    spec = sweep.parse_spec({"sweep": dict(name="pend_stability", plant="pendulum",
                                           task="velocity", duration=1.0, controllers=["mpc"]),
                             "grid": {"Hp": [1.0, 4.0]}})
    first = st.stability_map(spec)[0]
    assert len(_programs(tmp_path)) == 1

    def no_tracing(*a, **k):
        raise AssertionError("traced again")

    monkeypatch.setattr(jax.export, "export", no_tracing)
    again = st.stability_map(spec)[0]
    np.testing.assert_array_equal(first["rho"].to_numpy(), again["rho"].to_numpy())


def test_the_tuners_screening_and_check_programs_are_traced_once(tmp_path, monkeypatch):
    """`jaxmpc tune`'s screening, Jacobian (rho) and check programs go through the same
    cache: a new process (here: the in-process executables dropped) does not trace them
    again and gets the same numbers."""
    from jaxmpc import rollout as ro
    from jaxmpc import tuning
    from jaxmpc.tuning import screening
    from jaxmpc.tuning import search as S

    monkeypatch.setattr(cache, "_export_folder", lambda: tmp_path / "exports")
    monkeypatch.setattr(screening, "_COMPILED", {})
    cfg = ro.LoopConfig(plant="pendulum", task="velocity", controller="pid", duration=0.2)
    batch, _ = tuning.make_variants(cfg, payloads=[0.0, 0.05])
    prob = S.Problem(cfg, batch, {"kp": S.Range(0.1, 300.0), "ki": S.Range(1.0, 1e5)},
                     ({"anti_windup": "clamp"},), fixed={"kd": 0.0, "tau_f": 0.0})
    group = prob.groups[0]
    cands = S.sobol(prob.space, ("kp", "ki"), 4, seed=3)

    def run():
        res = S.screen(prob, group, cands, rho=True)
        ch = S.check(prob, group, {"kp": 1.0, "ki": 10.0})
        return res.objective, res.rho, ch.objective, ch.rho

    first = run()
    assert len(_programs(tmp_path)) == 4  # screen, jacobian, check, in-graph rho

    def no_tracing(*a, **k):
        raise AssertionError("traced again")

    monkeypatch.setattr(jax.export, "export", no_tracing)
    monkeypatch.setattr(screening, "_COMPILED", {})
    for a, b in zip(first, run()):
        np.testing.assert_array_equal(a, b)


def test_the_gradient_tuners_step_is_traced_once(tmp_path, monkeypatch):
    """`jaxmpc tune`'s gradient step (its optimiser state among the arguments and the
    results) goes through the same cache: the second tune does not trace it and ends
    with the same gains and loss."""
    from jaxmpc import rollout as ro
    from jaxmpc import tuning

    monkeypatch.setattr(cache, "_export_folder", lambda: tmp_path / "exports")
    cfg = ro.LoopConfig(plant="pendulum", task="velocity", controller="pid", duration=0.2)
    batch, _ = tuning.make_variants(cfg, payloads=[0.0, 0.05])

    def run():
        return tuning.tune(cfg, batch, tunable=("kp", "ki"), steps=2, starts=2)

    first = run()
    assert len(_programs(tmp_path)) == 1

    def no_tracing(*a, **k):
        raise AssertionError("traced again")

    monkeypatch.setattr(jax.export, "export", no_tracing)
    jax.clear_caches()
    again = run()
    assert again.loss == first.loss
    for a, b in zip(first.gains, again.gains):
        np.testing.assert_array_equal(a, b)
