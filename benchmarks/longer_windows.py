"""Does a tuned position file's loss window hide anything? Re-checks gains files on longer
windows than their spec's (the same tuning variants, the spec's dtype) and prints, per
window, the objective, the sse added since the previous window, the end speed and error,
and the minimum tension. A constant sse rate after the move is a bounded limit cycle; a
growing one is a mode the window hides.

Run:  python benchmarks/longer_windows.py [--durations 3 6 10] [FILE ...]
      (default: the shipped robot position pair; a file's spec is its [metadata] spec)
Record: docs/benchmarks/tenth_search/longer_windows.txt
"""

from __future__ import annotations

import argparse
import dataclasses
import tomllib
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = [ROOT / "sweeps/paper/tuned_pid_robot_position.toml",
           ROOT / "sweeps/paper/tuned_mpc_robot_position.toml"]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("files", nargs="*", type=Path, default=SHIPPED)
    ap.add_argument("--durations", nargs="+", type=float, default=[3.0, 6.0, 10.0])
    a = ap.parse_args()
    if any(d <= 0 for d in a.durations) or sorted(a.durations) != a.durations:
        raise SystemExit(f"--durations: got {a.durations}; expected increasing positive seconds")
    missing = [str(f) for f in a.files if not f.exists()]
    if missing:
        raise SystemExit(f"files: not found: {', '.join(missing)}")

    from jaxmpc.tuning import search as S, search_run as SR

    for f in a.files:
        spec = ROOT / tomllib.loads(f.read_text())["metadata"]["spec"]
        s = SR.load_search_spec(spec)
        s["constraints"] = dataclasses.replace(s["constraints"], holdout=False)  # tuning draws
        problem, _ = SR.build_problem(s)
        params, group = SR.candidate_from_file(problem.cfg, f)
        prev = None
        for T in a.durations:
            c = S.check(dataclasses.replace(problem, cfg=problem.cfg.replace(duration=T)),
                        group, params)
            sse = float(np.mean(c.sse))
            added = "" if prev is None else f"; +{sse - prev[0]:.3g} after {prev[1]:g} s"
            print(f"{f.name} ({spec.name}) {T:g} s: objective {c.objective:.7g}{added}; end speed "
                  f"{c.end_speed:.3f} rad/s, end error {1e3 * c.end_error:.3f} mrad, settled "
                  f"{c.settled}; min tension {np.min(c.min_tension):.3f} N; rho {c.rho:.5f}",
                  flush=True)
            prev = (sse, T)


if __name__ == "__main__":
    main()
