"""Sweeps: spec validation, batched == unbatched, resume after SIGKILL, sharding."""

import json
import os
import signal
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

from jaxmpc import rollout as ro
from jaxmpc import sweep

SPEC = """
[sweep]
name = "tiny"
plant = "pendulum"
task = "velocity"
duration = 0.2
controllers = ["mpc", "pid"]
samples = 2
seed = 3
chunk_size = 4

[grid]
Hp = [2, 6]
"model.inertia_pivot" = [-0.3, 0.2]

[random]
"payload.mass" = { dist = "uniform", low = 0.0, high = 0.05 }
"sensor.noise_std" = { dist = "loguniform", low = 1e-5, high = 1e-3 }
"""


def _write(tmp_path, text=SPEC, name="spec.toml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def _replace(old, new):
    assert old in SPEC
    return SPEC.replace(old, new)


BAD_SPECS = [
    ("unknown top-level table", SPEC + "\n[extra]\nx = 1\n", "extra"),
    ("unknown sweep key", _replace('seed = 3', 'seed = 3\nsped = 1'), "sweep.sped"),
    ("wrong type", _replace('duration = 0.2', 'duration = "long"'), "sweep.duration"),
    ("out-of-range duration", _replace('duration = 0.2', 'duration = -1.0'), "sweep.duration"),
    ("unknown plant", _replace('"pendulum"', '"crane"'), "sweep.plant"),
    ("unknown task", _replace('"velocity"', '"force"'), "sweep.task"),
    ("unknown controller", _replace('["mpc", "pid"]', '["mpc", "lqr"]'), "sweep.controllers"),
    ("empty controllers", _replace('["mpc", "pid"]', '[]'), "sweep.controllers"),
    ("empty axis", _replace('Hp = [2, 6]', 'Hp = []'), "grid.Hp"),
    ("axis not a list", _replace('Hp = [2, 6]', 'Hp = 4'), "grid.Hp"),
    ("Hp below 1", _replace('Hp = [2, 6]', 'Hp = [0, 6]'), "grid.Hp"),
    ("relative error below -95 %", _replace('[-0.3, 0.2]', '[-1.5, 0.2]'), "grid.model.inertia_pivot"),
    ("unknown parameter", _replace('"model.inertia_pivot"', '"model.colour"'), "grid.model.colour"),
    ("robot-only parameter", _replace('"model.inertia_pivot"', '"model.geometry_mm"'),
     "grid.model.geometry_mm"),
    ("unknown distribution", _replace('dist = "uniform"', 'dist = "cauchy"'), "random.payload.mass.dist"),
    ("high below low", _replace('low = 0.0, high = 0.05', 'low = 0.05, high = 0.0'),
     "random.payload.mass.high"),
    ("negative payload", _replace('low = 0.0, high = 0.05', 'low = -1.0, high = 0.05'),
     "random.payload.mass.low"),
    ("loguniform from zero", _replace('low = 1e-5, high = 1e-3', 'low = 0.0, high = 1e-3'),
     "random.sensor.noise_std.low"),
    ("bad static value", _replace('Hp = [2, 6]', 'Hp = [2, 6]\ndisturbance = ["psychic"]'),
     "grid.disturbance"),
    ("unknown loop key", SPEC + '\n[loop]\nquantise = true\n', "loop.quantise"),
    ("bad loop value", SPEC + '\n[loop]\nfk_iterations = "three"\n', "loop"),
    ("negative pid gain", SPEC + '\n[pid]\nkp = -1.0\nki = 1.0\nkd = 0.0\n', "pid.kp"),
    ("missing pid gain", SPEC + '\n[pid]\nkp = 1.0\nki = 1.0\n', "pid.kd"),
    ("missing gains file", SPEC + '\n[pid]\ngains_file = "nope.toml"\n', "pid.gains_file"),
    ("bad TOML", SPEC + "\n[[[\n", "not valid TOML"),
]


@pytest.mark.parametrize("label,text,field", BAD_SPECS, ids=[b[0] for b in BAD_SPECS])
def test_bad_spec_names_the_field(tmp_path, label, text, field):
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        sweep.load_spec(_write(tmp_path, text))


def test_variant_table_is_deterministic_and_complete(tmp_path):
    spec = sweep.load_spec(_write(tmp_path))
    a, b = sweep.variant_table(spec), sweep.variant_table(spec)
    assert spec.n_variants == 2 * 2 * 2
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    assert sorted(set(zip(a["Hp"], a["model.inertia_pivot"]))) == [
        (2.0, -0.3), (2.0, 0.2), (6.0, -0.3), (6.0, 0.2)]


def test_rows_equal_unbatched_rollouts(tmp_path):
    spec = sweep.load_spec(_write(tmp_path))
    result = sweep.run_sweep(spec, tmp_path / "out", progress=False)
    df = pd.read_parquet(result.table_path)
    assert len(df) == spec.n_variants * 2
    assert set(df["status"]) <= set(sweep.STATUSES)
    table = sweep.variant_table(spec)
    dtype = jnp.result_type(float)
    for controller in spec.controllers:
        cfg = sweep.loop_config(spec, controller)
        base = sweep.base_scenario(spec, cfg)
        run = jax.jit(lambda values: ro.rollout(cfg, sweep.build_scenario(spec, cfg, base, values)))
        for i in (0, 3, 6):
            values = {a: jnp.asarray(table[a][i], dtype) for a in ("Hp", "model.inertia_pivot",
                                                                    "payload.mass", "sensor.noise_std")}
            values["variant"] = jnp.asarray(i, jnp.int32)
            cols = sweep.metric_columns(jax.tree_util.tree_map(lambda x: np.asarray(x)[None],
                                                               run(values)), cfg)
            row = df[(df["controller"] == controller) & (df["variant"] == i)].iloc[0]
            for name in ("rms_error", "max_error", "rms_du", "sse", "rms_current"):
                # Same function, batched or not: XLA may reassociate the vmapped
                # reductions, so equality is to a few float64 ulps, not bitwise.
                np.testing.assert_allclose(row[name], cols[name][0], rtol=1e-12, atol=1e-15)
            assert row["status"] == cols["status"][0]


def test_programs_are_traced_in_the_calling_thread_mpc_first(tmp_path, monkeypatch):
    """compile_runners traces one program at a time in the calling thread, the MPC's
    first even when the spec lists it last (tracing holds the GIL; the compiles run in
    the pool), and returns them in the jobs' order."""
    import threading

    from jaxmpc.sweep import run as sweep_run

    spec = sweep.load_spec(_write(tmp_path, _replace('["mpc", "pid"]', '["pid", "mpc"]')))
    traced, real = [], sweep_run.exported

    def recording(fn, args, key):
        traced.append(("mpc" if "controller='mpc'" in key else "pid", threading.get_ident()))
        return real(fn, args, key)

    monkeypatch.setattr(sweep_run, "exported", recording)
    chunk = sweep_run.chunk_size(spec)
    runners = sweep_run.compile_runners(spec, list(sweep_run.plan(spec, chunk)), chunk)
    assert [c for c, _ in traced] == ["mpc", "pid"]
    assert {t for _, t in traced} == {threading.get_ident()}
    assert [program[0] for program in runners] == ["pid", "mpc"]


def test_existing_output_needs_force(tmp_path):
    spec = sweep.load_spec(_write(tmp_path))
    out = tmp_path / "out"
    out.mkdir()
    with pytest.raises(FileExistsError, match="--force"):
        sweep.run_sweep(spec, out, progress=False)


_RUNNER = """
import os, signal, sys
from jaxmpc import sweep
from jaxmpc.io import results as store
if os.environ.get("KILL_AFTER_CHUNKS"):  # SIGKILL itself once that many chunks are written
    write, written = store.write_chunk, []
    def write_then_die(*args, **kwargs):
        write(*args, **kwargs)
        written.append(1)
        if len(written) == int(os.environ["KILL_AFTER_CHUNKS"]):
            os.kill(os.getpid(), signal.SIGKILL)
    store.write_chunk = write_then_die
spec = sweep.load_spec(sys.argv[1])
sweep.run_sweep(spec, sys.argv[2], resume=len(sys.argv) > 3, progress=False)
"""


def _run(args, env=None, **kw):
    return subprocess.Popen([sys.executable, "-c", _RUNNER, *map(str, args)],
                            env={**os.environ, **(env or {})}, **kw)


def test_sigkill_then_resume_is_bit_identical(tmp_path):
    spec_path = _write(tmp_path)
    reference = _run([spec_path, tmp_path / "ref"])
    # Killed between chunks 2 and 3 (of 4): deterministic, where a kill from outside
    # races a sweep whose chunks take milliseconds once compiled.
    victim = _run([spec_path, tmp_path / "killed"], env={"KILL_AFTER_CHUNKS": "2"})
    assert victim.wait() == -signal.SIGKILL
    assert reference.wait() == 0
    chunks = tmp_path / "killed" / "chunks"
    assert len(list(chunks.glob("*.parquet"))) == 2
    assert not (tmp_path / "killed" / "results.parquet").exists()
    resumed = _run([spec_path, tmp_path / "killed", "--resume"])
    assert resumed.wait() == 0
    a = pd.read_parquet(tmp_path / "ref" / "results.parquet")
    b = pd.read_parquet(tmp_path / "killed" / "results.parquet")
    pd.testing.assert_frame_equal(a, b, check_exact=True)


def _cli_sweep(spec_path, out, env, cache=False):
    cmd = [sys.executable, "-m", "jaxmpc.cli", *([] if cache else ["--no-cache"]), "sweep",
           str(spec_path), "--out", str(out), "--quiet", "--no-replays"]
    return subprocess.run(cmd, env={**os.environ, **env}, capture_output=True, text=True)


def test_sharded_over_four_cpu_devices_matches_one(tmp_path):
    # JAXMPC_CPU_DEVICES, the public knob: the CLI splits the CPU before JAX starts.
    spec_path = _write(tmp_path)
    x64 = {"JAX_ENABLE_X64": "1"}
    for n in (4, 1):
        done = _cli_sweep(spec_path, tmp_path / str(n), {"JAXMPC_CPU_DEVICES": str(n), **x64})
        assert done.returncode == 0, done.stderr
    meta = json.loads((tmp_path / "4" / "tiny" / "meta.json").read_text())
    assert len(meta["devices"]) == 4 and meta["programs"] == 2  # mpc and pid, compiled together
    a = pd.read_parquet(tmp_path / "4" / "tiny" / "results.parquet")
    b = pd.read_parquet(tmp_path / "1" / "tiny" / "results.parquet")
    # Sharding splits the batch, not any per-variant arithmetic; a different
    # per-device batch may vectorise reductions differently: float64 ulps.
    pd.testing.assert_frame_equal(a, b, check_exact=False, rtol=1e-12)


def test_sliced_rows_on_four_devices_match_one_vmap_on_one(tmp_path):
    # JAXMPC_VMAP_WIDTH (jaxmpc.core.batching): 16 rows a chunk over 4 devices, each
    # device's 4 rows run as 2 sequential slices of 2 (shard_map + lax.map), against
    # one vmap over all 16 on one device. The sliced sweep runs twice with a compile
    # cache: the second from the stored traced (exported) shard_map programs.
    spec_path = _write(tmp_path, SPEC.replace("chunk_size = 4", "chunk_size = 16"))
    env = {"JAX_ENABLE_X64": "1", "JAXMPC_CACHE_DIR": str(tmp_path / "cache")}
    runs = (("4", "3", True), ("4 again", "3", True), ("1", "off", False))
    for name, width, cache in runs:
        done = _cli_sweep(spec_path, tmp_path / name, {"JAXMPC_CPU_DEVICES": name.split()[0],
                                                       "JAXMPC_VMAP_WIDTH": width, **env}, cache)
        assert done.returncode == 0, done.stderr
    assert list((tmp_path / "cache" / "exports").glob("*.jaxexport"))
    widths = [json.loads((tmp_path / name / "tiny" / "meta.json").read_text())["vmap_width"]
              for name, _, _ in runs]
    assert widths == [3, 3, None]  # the variable reached the runs (and is recorded)
    a, again, b = (pd.read_parquet(tmp_path / name / "tiny" / "results.parquet")
                   for name, _, _ in runs)
    pd.testing.assert_frame_equal(a, again, check_exact=True)  # the same program
    # A shorter batch may vectorise reductions differently: float64 ulps.
    pd.testing.assert_frame_equal(a, b, check_exact=False, rtol=1e-12)


def test_a_bad_vmap_width_is_refused_before_any_work(tmp_path):
    done = _cli_sweep(_write(tmp_path), tmp_path / "out", {"JAXMPC_VMAP_WIDTH": "wide"})
    assert done.returncode == 2
    assert "JAXMPC_VMAP_WIDTH" in done.stderr and "'off'" in done.stderr
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("value", ["0", "many", "100000"])
def test_a_bad_cpu_device_count_is_refused_before_any_work(tmp_path, value):
    done = _cli_sweep(_write(tmp_path), tmp_path / "out", {"JAXMPC_CPU_DEVICES": value})
    assert done.returncode == 2
    assert "JAXMPC_CPU_DEVICES" in done.stderr and "[1, 256]" in done.stderr
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("backend, says", [("pallas", "'pallas' exists for"),
                                           ("cuda", "expected one of")])
def test_a_bad_backend_override_is_refused_before_any_work(tmp_path, backend, says):
    spec_path = _write(tmp_path)  # a pendulum spec: no fused kernel
    cmd = [sys.executable, "-m", "jaxmpc.cli", "--no-cache", "sweep", str(spec_path), "--out",
           str(tmp_path / "out"), "--backend", backend]
    done = subprocess.run(cmd, capture_output=True, text=True)
    assert done.returncode == 2 and "--backend" in done.stderr and says in done.stderr
    assert not (tmp_path / "out").exists()


def test_a_backend_override_is_recorded_for_resume_and_replay(tmp_path):
    import dataclasses
    import json

    from jaxmpc.sweep.replay import spec_of

    spec = sweep.load_spec(_write(tmp_path))
    out = tmp_path / "out"
    sweep.run_sweep(spec, out, progress=False, say=lambda m: None)
    meta = json.loads((out / "meta.json").read_text())
    assert meta["backend"] == "jax" and spec_of(meta, out, lambda m: None).backend == "jax"
    assert spec_of({**meta, "backend": "mjx"}, out, lambda m: None).backend == "mjx"
    with pytest.raises(ValueError, match="backend"):  # resuming on another backend
        sweep.run_sweep(dataclasses.replace(spec, backend="mjx"), out, resume=True,
                        progress=False)


def test_default_cpu_devices_reads_the_environment(monkeypatch):
    from jaxmpc.core import devices

    monkeypatch.delenv("JAXMPC_CPU_DEVICES", raising=False)
    assert devices.default_cpu_devices() == devices.DEFAULT_PER_CORE * devices.usable_cores()
    for value, n in (("off", 1), ("3", 3), (" 8 ", 8)):
        monkeypatch.setenv("JAXMPC_CPU_DEVICES", value)
        assert devices.default_cpu_devices() == n
    # After JAX has started, split_cpu changes nothing (started here first: run first in a
    # fresh worker, the call would give every later test of that worker 3 devices).
    jax.devices()
    assert devices.split_cpu(3) == len(jax.devices("cpu"))
    # A count the user set in XLA_FLAGS stands when the variable is not set.
    monkeypatch.delenv("JAXMPC_CPU_DEVICES")
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_foo=1 --xla_force_host_platform_device_count=3")
    assert devices.split_cpu() == 3


def test_two_process_shares_assemble_the_same_table(tmp_path):
    # The multi-host recipe of the README, in one process: two disjoint shares.
    spec = sweep.load_spec(_write(tmp_path))
    for share in (0, 1):
        sweep.run_sweep(spec, tmp_path / "shared", resume=True, progress=False,
                        chunk_filter=lambda i, s=share: i % 2 == s)
    whole = sweep.run_sweep(spec, tmp_path / "whole", progress=False)
    pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "shared" / "results.parquet"),
                                  pd.read_parquet(whole.table_path), check_exact=True)
