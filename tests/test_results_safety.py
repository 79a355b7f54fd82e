"""Results folders are safe: names stay inside --out, --force removes only what jaxmpc
wrote, corrupt chunks are recomputed on --resume, a second writer is refused, and a
sweep too large for memory is refused before any work."""

import json
import os
import subprocess
import sys
import textwrap

import pandas as pd
import pytest

from jaxmpc import cli, sweep
from jaxmpc.io import results as store
from specs import TINY_PENDULUM_SPEC

SPEC = TINY_PENDULUM_SPEC


def _spec(tmp_path, text=SPEC):
    path = tmp_path / "spec.toml"
    path.write_text(textwrap.dedent(text))
    return path


@pytest.mark.parametrize("name", ["../escaped", "../../somewhere", "a/b", "/abs", "..", "."])
def test_a_traversal_name_is_refused_before_any_work(tmp_path, capsys, name):
    spec = _spec(tmp_path, SPEC.replace('name = "tiny"', f'name = "{name}"'))
    victim = tmp_path / "somewhere"
    victim.mkdir()
    (victim / "keep.txt").write_text("not jaxmpc's")
    assert cli.main(["sweep", str(spec), "--out", str(tmp_path / "results"), "--force"]) == 2
    err = capsys.readouterr().err
    assert "sweep.name" in err and "plain name" in err
    assert (victim / "keep.txt").read_text() == "not jaxmpc's"
    assert not (tmp_path / "results").exists()


def test_output_dir_refuses_what_resolves_outside(tmp_path):
    assert store.output_dir(tmp_path, "ok-name.1") == (tmp_path / "ok-name.1").resolve()
    (tmp_path / "link").symlink_to(tmp_path.parent)
    with pytest.raises(store.OutputError, match="outside"):
        store.output_dir(tmp_path, "link")


def test_force_refuses_a_folder_jaxmpc_did_not_write(tmp_path, capsys):
    spec = sweep.load_spec(_spec(tmp_path))
    out = tmp_path / "results" / "tiny"
    out.mkdir(parents=True)
    (out / "thesis.tex").write_text("precious")
    with pytest.raises(store.OutputError, match=str(out)):
        sweep.run_sweep(spec, out, force=True, progress=False)
    assert (out / "thesis.tex").read_text() == "precious"
    # A folder it did write is replaced, and the removal is reported.
    other = tmp_path / "results" / "mine"
    sweep.run_sweep(spec, other, progress=False)
    said = []
    sweep.run_sweep(spec, other, force=True, progress=False, say=said.append)
    assert any("removed" in s and str(other) in s for s in said)
    assert json.loads((other / "meta.json").read_text())["written_by"] == "jaxmpc"


def test_a_corrupt_chunk_is_recomputed_and_the_table_is_bit_identical(tmp_path):
    spec = sweep.load_spec(_spec(tmp_path))
    ref = sweep.run_sweep(spec, tmp_path / "ref", progress=False)
    out = tmp_path / "hurt"
    sweep.run_sweep(spec, out, progress=False)
    chunks = sorted((out / "chunks").glob("*.parquet"))
    assert len(chunks) == 2
    truncated, missing_sum = chunks
    truncated.write_bytes(truncated.read_bytes()[:50])  # a torn write
    (missing_sum.parent / (missing_sum.name + ".sha256")).unlink()  # killed before its checksum
    (out / "results.parquet").unlink()
    said = []
    result = sweep.run_sweep(spec, out, resume=True, progress=False, say=said.append)
    assert sorted(result.recomputed) == sorted(c.name for c in chunks)
    assert any("checksum mismatch" in s for s in said) and any("no checksum" in s for s in said)
    pd.testing.assert_frame_equal(pd.read_parquet(ref.table_path),
                                  pd.read_parquet(result.table_path), check_exact=True)


def test_a_second_writer_is_refused(tmp_path):
    spec = sweep.load_spec(_spec(tmp_path))
    out = tmp_path / "busy"
    out.mkdir()
    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        (out / ".lock").write_text(f"{os.uname().nodename} {holder.pid}\n")
        (out / "meta.json").write_text(json.dumps({"written_by": "jaxmpc", "spec": spec.source,
                                                   "chunk_size": 2}))
        with pytest.raises(store.OutputError, match=f"pid {holder.pid}"):
            sweep.run_sweep(spec, out, resume=True, progress=False)
    finally:
        holder.kill()
        holder.wait()
    # The holder is gone: its stale lock is taken over.
    result = sweep.run_sweep(spec, out, resume=True, progress=False)
    assert result.table_path.exists() and not (out / ".lock").exists()


def test_a_share_lock_blocks_an_exclusive_writer(tmp_path):
    out = tmp_path / "shared"
    with store.FolderLock(out, share=True):
        with pytest.raises(store.OutputError, match="sharing"):
            with store.FolderLock(out):
                pass
        with store.FolderLock(out, share=True):  # another share is fine
            pass


def test_an_oversized_sweep_is_refused_before_any_work(tmp_path, capsys, monkeypatch):
    huge = SPEC.replace("samples = 2", "samples = 1000000000").replace(
        "Hp = [2, 6]", "Hp = [2, 3, 4, 5, 6, 7, 8, 9, 10, 11]")
    path = _spec(tmp_path, huge)
    monkeypatch.setattr(sweep, "run_sweep", lambda *a, **k: pytest.fail("ran"))
    assert cli.main(["sweep", str(path), "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert "10,000,000,000 variants" in err and "stream = true" in err
    assert not (tmp_path / "r").exists()
    # Streamed, its size is accepted (and printed) before any work starts.
    spec = sweep.load_spec(_spec(tmp_path, huge.replace("chunk_size = 2",
                                                        "chunk_size = 2\nstream = true")))
    assert sweep.check_size(spec)["rows"] == 10**10
