"""Replaying rows of a sweep (bit for bit), and the one-page report.html."""

import json
import os
import shutil
import subprocess
import tempfile
import textwrap
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from jaxmpc import cli, report, sweep
from jaxmpc.sweep.replay import ReplayMismatch, Replayer, flagged_rows, select_rows

# 12 variants per controller in chunks of 5 (the last one padded); a PID gains file
# given relative to the spec; an error bound that flags runs as diverged.
SPEC = """
[sweep]
name = "tiny"
plant = "pendulum"
task = "position"
duration = 0.3
controllers = ["mpc", "pid"]
samples = 3
seed = 3
chunk_size = 5

[grid]
Hp = [1, 6]
"model.inertia_pivot" = [-0.3, 4.0]

[random]
"payload.mass" = { dist = "uniform", low = 0.0, high = 3.0 }
"sensor.noise_std" = { dist = "loguniform", low = 1e-5, high = 1e-3 }

[pid]
gains_file = "gains/pid.toml"

[loop]
error_bound = 0.05
"""
GAINS = """
[pid]
kp = 8.0
ki = 40.0
kd = 0.3
derivative = "error"
"""


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    root = tmp_path_factory.mktemp("replay")
    (root / "gains").mkdir()
    (root / "gains" / "pid.toml").write_text(textwrap.dedent(GAINS))
    (root / "spec.toml").write_text(textwrap.dedent(SPEC))
    out = root / "results" / "tiny"
    sweep.run_sweep(sweep.load_spec(root / "spec.toml"), out, progress=False, say=lambda m: None)
    return out


def test_meta_records_what_a_replay_needs(folder):
    meta = json.loads((folder / "meta.json").read_text())
    assert Path(meta["spec_dir"]).is_absolute()
    assert meta["gains_files"]["pid"]["text"] == textwrap.dedent(GAINS)
    assert meta["wall_time_s"] > 0 and meta["finished"] is True
    assert meta["x64"] is True and meta["chunk_size"] == 5


def test_every_row_replays_bit_for_bit(folder):
    replayer = Replayer(folder)
    assert replayer.same_machine
    df = replayer.table
    assert set(df["status"]) >= {"diverged"}  # the flagged path is exercised
    for row in range(len(df)):
        r = replayer.replay(row)
        assert r.exact, (row, r.verdict())
        for column in sweep.METRIC_COLUMNS:
            assert np.asarray(r.replayed[column]).tobytes() == \
                np.asarray(df.at[row, column]).tobytes()
        assert r.variant["controller"] == df.at[row, "controller"]
        assert r.variant["payload.mass"] == df.at[row, "payload.mass"]
        assert r.metrics.traces.y.shape == (r.cfg.n_steps, 1)


def test_a_traced_sweep_hands_its_programs_to_the_replays(folder, tmp_path, monkeypatch):
    # On an accelerator the chunks run the replays' traced programs (traces dropped on the
    # device) and the report reuses them; pretend to be one (a CPU runs untraced).
    import pandas as pd

    from jaxmpc.sweep import run

    spec = sweep.load_spec(folder.parent.parent / "spec.toml")
    monkeypatch.setattr(run.jax, "default_backend", lambda: "gpu")
    assert run.runs_traced(spec, 5)
    result = sweep.run_sweep(spec, tmp_path / "tiny", progress=False, say=lambda m: None,
                             replay_programs=True)
    assert set(result.replay_programs) == {("mpc", ()), ("pid", ())}
    assert all(cfg.traces for _, cfg in result.replay_programs.values())
    # The same rows as the untraced sweep, bit for bit, and exact replays through them.
    pd.testing.assert_frame_equal(Replayer(folder).table, Replayer(result.out_dir).table)
    replayer = Replayer(result.out_dir, programs=result.replay_programs)
    for row in (0, 13):
        assert replayer.replay(row).exact
    assert replayer._runners.keys() == result.replay_programs.keys()  # nothing compiled anew
    monkeypatch.setattr(run, "MAX_TRACE_BYTES", 1000)  # traces too large: untraced chunks
    assert not run.runs_traced(spec, 5)


def test_public_api_and_overlay(folder):
    metrics, variant = sweep.replay(folder, 7, overlay=True)
    assert variant["row"] == 7 and variant["controller"] == "mpc"
    assert metrics.traces is not None and metrics.traces.t.shape == (150,)
    r = Replayer(folder).replay(14, overlay=True)  # a PID row; the MPC overlaid
    assert r.exact and r.overlay.exact and r.overlay.variant["controller"] == "mpc"
    assert r.overlay.variant["variant"] == r.variant["variant"]


def test_a_changed_stored_value_is_caught(folder, tmp_path):
    import pandas as pd

    copy = tmp_path / "tiny"
    shutil.copytree(folder, copy)
    df = pd.read_parquet(copy / "results.parquet")
    df.loc[2, "rms_error"] = np.nextafter(df.loc[2, "rms_error"], np.inf)  # one ulp
    df.to_parquet(copy / "results.parquet")
    r = Replayer(copy).replay(2)
    assert r.mismatches == ("rms_error",) and not r.exact
    with pytest.raises(ReplayMismatch, match="rms_error"):
        sweep.replay(copy, 2)


def test_moved_gains_file_uses_the_stored_copy(folder):
    meta = json.loads((folder / "meta.json").read_text())
    gains = Path(meta["gains_files"]["pid"]["path"])
    moved = gains.with_suffix(".moved")
    notes = []
    gains.rename(moved)
    try:
        r = Replayer(folder, say=notes.append).replay(13)
    finally:
        moved.rename(gains)
    assert r.exact and any("copy in meta.json" in n for n in notes)


def test_other_dtype_is_refused(folder, tmp_path):
    copy = tmp_path / "tiny"
    shutil.copytree(folder, copy)
    meta = json.loads((copy / "meta.json").read_text())
    (copy / "meta.json").write_text(json.dumps({**meta, "x64": False}))
    with pytest.raises(ValueError, match="JAX_ENABLE_X64=0"):
        Replayer(copy)
    assert cli.main(["replay", str(copy), "--row", "0"]) == 2


def test_row_selection(folder):
    df = report.load(folder)
    assert select_rows(df, worst="rms_error", k=2) == \
        list(df["rms_error"].sort_values(ascending=False).index[:2])
    assert select_rows(df, worst="min_tension", where="controller == 'pid'", k=1)[0] >= 12
    assert select_rows(df, where="`payload.mass` > 2.0", k=50) == \
        list(df.index[df["payload.mass"] > 2.0])
    assert all(df.at[r, "status"] == "diverged" for r in flagged_rows(df, 2)["diverged"])
    for kwargs, message in [({}, "give --row"), ({"rows": [99]}, "row number"),
                            ({"worst": "status"}, "--worst"), ({"where": "nope >"}, "--where"),
                            ({"rows": [1], "worst": "sse"}, "not both"),
                            ({"where": "Hp > 100"}, "no row matches")]:
        with pytest.raises(ValueError, match=message):
            select_rows(df, **kwargs)


def test_cli_replay(folder, tmp_path):
    assert cli.main(["replay", str(folder), "--worst", "rms_error", "--k", "2", "--overlay",
                     "--out", str(tmp_path)]) == 0
    assert len(list(tmp_path.glob("row_*_overlay.png"))) == 2
    assert cli.main(["replay", str(folder), "--where", "Hp >"]) == 2


class _Links(HTMLParser):
    def __init__(self):
        super().__init__()
        self.images = []

    def handle_starttag(self, tag, attrs):
        if tag == "img":
            self.images.append(dict(attrs)["src"])


def test_report_html(folder):
    text, written = report.report(folder, k=2)
    page = folder / "report.html"
    assert page in written and "controller" in text
    body = page.read_text()
    assert "<script" not in body.lower()
    links = _Links()
    links.feed(body)
    assert links.images, "no images"
    for src in links.images:  # every image it links exists
        assert (folder / src).is_file(), src
    plots = sorted((folder / "plots").glob("*.png"))
    assert plots
    for p in plots:  # it names and embeds every plot
        assert f"plots/{p.name}" in links.images and p.name in body
    df = report.load(folder)
    for row in flagged_rows(df, 2)["diverged"]:
        assert f"replays/row_{row}.png" in links.images
        assert f"row {row}" in body
    assert "bit for bit" in body and "DIFFERS" not in body
    meta = json.loads((folder / "meta.json").read_text())
    for shown in (meta["git_commit"], meta["versions"]["jax"], meta["devices"][0],
                  "wall time", 'gains_file = &quot;gains/pid.toml&quot;'):
        assert shown in body, shown


@pytest.mark.skipif(not (shutil.which("chromium") and os.environ.get("JAXMPC_BROWSER") == "1"),
                    reason="opt-in: needs chromium on PATH and JAXMPC_BROWSER=1")
def test_report_opens_in_a_headless_browser(folder, tmp_path):
    report.report(folder, k=1)
    shot = tmp_path / "report.png"
    subprocess.run(["chromium", "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                    "--no-first-run", "--disable-background-networking",
                    "--disable-component-update", "--disable-sync",
                    f"--user-data-dir={tempfile.mkdtemp()}", f"--screenshot={shot}",
                    "--window-size=1280,2400", (folder / "report.html").resolve().as_uri()],
                   check=True, capture_output=True, timeout=120)
    assert shot.stat().st_size > 10_000
