"""First and second run of the command line with the persistent compile cache.

Each command runs twice, each time in a fresh subprocess, against a fresh,
empty cache folder (JAXMPC_CACHE_DIR=<tmp>/cache): the first run compiles and
fills the cache, the second loads from it. A third run with `--no-cache`
gives the uncached time for comparison (--skip-nocache to skip it).

Commands (outputs under a temporary folder):
  demo       jaxmpc sweep sweeps/demo_pendulum.toml sweeps/demo_robot.toml --force --out T
  tune       jaxmpc tune <small pendulum PID spec: 0.5 s, 3 Adam steps, 2 starts>
  search     jaxmpc tune <small pendulum PID search spec: 2 groups x 16 Sobol points, a
             local round, no gradient steps: the screening, rho and check programs>
  stability  jaxmpc stability <small robot spec: 4 horizons x 2 mass errors>

Prints wall seconds per run and second / first. Target: demo second <= 40 %
of the first.

Usage:
  python benchmarks/compile_cache.py                       # all four
  python benchmarks/compile_cache.py --commands demo
  JAXMPC_SMOKE=1 python benchmarks/compile_cache.py        # all but the demo
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

from _bench import SMOKE  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent

TUNE_SPEC = """
[tune]
plant = "pendulum"
task = "velocity"
controller = "pid"
duration = 0.5
[parameters]
tune = ["kp", "ki"]
[variants]
seed = 0
[variants.grid]
"payload.mass" = [0.0, 0.05]
[optimizer]
steps = 3
starts = 2
[evaluate]
compare_mpc = false
"""

SEARCH_SPEC = """
[tune]
plant = "pendulum"
task = "velocity"
controller = "pid"
duration = 0.5
[variants]
seed = 0
[variants.grid]
"payload.mass" = [0.0, 0.05]
[search]
kp = [0.1, 1000.0]
ki = [1.0, 1.0e6]
fixed = {kd = 0.0, tau_f = 0.0}
[search.static]
anti_windup = ["clamp", "none"]
[budget]
n_screen = 16
top_k = 1
refine_groups = 1
steps = 0
local_rounds = 1
"""

STABILITY_SPEC = """
[sweep]
name = "stability_small"
plant = "cable_robot"
task = "position"
duration = 0.2
controllers = ["mpc", "pid"]
seed = 0
[grid]
Hp = [2, 4, 8, 14]
"model.mass" = [-0.2, 0.2]
"""


def commands(tmp: Path) -> dict[str, list[str]]:
    (tmp / "tune_small.toml").write_text(TUNE_SPEC)
    (tmp / "stability_small.toml").write_text(STABILITY_SPEC)
    (tmp / "search_small.toml").write_text(SEARCH_SPEC)
    cli = [sys.executable, "-m", "jaxmpc.cli"]
    return {
        "demo": cli + ["sweep", "sweeps/demo_pendulum.toml", "sweeps/demo_robot.toml", "--force",
                       "--quiet", "--out", str(tmp / "demo")],
        "tune": cli + ["tune", str(tmp / "tune_small.toml"), "--force", "--quiet",
                       "--out", str(tmp / "tune")],
        "search": cli + ["tune", str(tmp / "search_small.toml"), "--force", "--quiet",
                         "--out", str(tmp / "search")],
        "stability": cli + ["stability", str(tmp / "stability_small.toml"),
                            "--out", str(tmp / "stability")],
    }


def run(cmd: list[str], cache: str, extra: list[str] = ()) -> tuple[float, int, str]:
    env = dict(os.environ, JAXMPC_CACHE_DIR=cache)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT)] + [p for p in [env.get("PYTHONPATH")] if p])
    # the global flag goes before the sub-command
    cmd = cmd[:3] + list(extra) + cmd[3:]
    t = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    return time.perf_counter() - t, proc.returncode, (proc.stdout + proc.stderr)[-2000:]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--commands", nargs="*",
                    default=["tune", "search", "stability"] if SMOKE
                    else ["demo", "tune", "search", "stability"])
    ap.add_argument("--skip-nocache", action="store_true")
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        cmds = commands(tmp)
        for name in args.commands:
            cache = tmp / f"cache_{name}"
            times = []
            for label in ("first", "second"):
                t, rc, tail = run(cmds[name], str(cache))
                if rc:  # a failed command's time is not a compile-cache figure
                    raise SystemExit(f"{name} ({label}) failed, rc {rc}:\n{tail}")
                times.append(t)
                print(f"  {name} {label}: {t:.1f} s", flush=True)
            n_files = sum(1 for _ in cache.rglob("*") if _.is_file())
            size = sum(f.stat().st_size for f in cache.rglob("*") if f.is_file()) / 1e6
            nocache = float("nan")
            if not args.skip_nocache:
                nocache, rc, tail = run(cmds[name], str(cache), ["--no-cache"])
                if rc:
                    raise SystemExit(f"{name} (--no-cache) failed, rc {rc}:\n{tail}")
                print(f"  {name} --no-cache: {nocache:.1f} s", flush=True)
            rows.append((name, times[0], times[1], nocache, n_files, size))
    print()
    print(f"{'command':<10} {'first [s]':>10} {'second [s]':>11} {'second/first':>13} "
          f"{'--no-cache [s]':>15} {'cache entries':>14} {'cache MB':>9}")
    for name, a, b, c, n, mb in rows:
        print(f"{name:<10} {a:>10.1f} {b:>11.1f} {b / a:>13.0%} {c:>15.1f} {n:>14} {mb:>9.1f}")


if __name__ == "__main__":
    main()
