"""How rugged is a tuning criterion around its best points, and how much of a best score
is quantiser luck? (issue 12: comparing tuners on a deterministic quantised loss.)

For the shipped gains file of a tuning spec and for every method's best point in a
recorded baselines run (`tuning_baselines.py --json`): the spec's criterion at the point,
and over `--samples` points log-uniform within a factor exp(+-rel) of each parameter
(the point itself included): the minimum, the 10th percentile and the median. Then the
same on the criterion averaged over encoder noise (`--noise` rad, `--seeds` draws a
variant: a sub-count noise moves only which quantiser level a reading lands on), which
estimates each point's expected loss instead of one realisation's.

Usage:
    python benchmarks/loss_ruggedness.py --spec sweeps/tune_pendulum_velocity.toml \\
        --baselines docs/benchmarks/tuning_baselines_pendulum_pid_full.json
(float64; about 5 minutes for the pendulum PID on 2 CPU cores.) For a spec whose variants
already average a noise (the pendulum's, since 2026-12-21), `--noise 0` measures its own
criterion only; `--baselines` takes several JSON files.
"""
import argparse
import json
import sys
import time
from pathlib import Path

import jax
jax.config.update("jax_enable_x64", True)
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from jaxmpc.tuning import search as S  # noqa: E402
from jaxmpc.tuning import search_run  # noqa: E402
from challenge_shipped import shipped_point  # noqa: E402
from tension_margin import perturbed_problem  # noqa: E402


def points(s, problem, baselines):
    """[(label, group, params)]: the shipped file's point, then each baseline's best."""
    params, group, path = shipped_point(s, problem)
    shared = {k: np.ravel(v) for k, v in params.items() if k in problem.space}
    if any(np.ptp(v) for v in shared.values()):  # the boxes vary gains shared by the joints
        raise ValueError(f"{path}: per-joint gains; this benchmark perturbs shared gains only")
    out = [(f"shipped {path.name}", group, {k: float(v[0]) for k, v in shared.items()})]
    groups = {S.group_name(g): g for g in problem.all_groups()}
    runs = [run for name in baselines for run in json.loads(Path(name).read_text())]
    for run in runs:
        for row in run["rows"][1:]:
            if row["params"] is not None:
                out.append((row["method"], groups[row["group"]], row["params"]))
    return out


def spread(problem, group, centre, rel, n, rng):
    """(objective at centre, min, p10, median) over n points around it (centre first)."""
    cands = {k: v * np.exp(rng.uniform(-rel, rel, n)) for k, v in centre.items()}
    cands = {k: np.concatenate([[centre[k]], v[1:]]) for k, v in cands.items()}
    o = S.screen(problem, group, cands, rho=True)
    o = np.where(o.feasible, o.objective, np.inf)
    return o[0], np.min(o), np.percentile(o, 10), np.median(o)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--spec", required=True)
    ap.add_argument("--baselines", nargs="*", default=[],
                    help="tuning_baselines.py --json files (their methods' best points)")
    ap.add_argument("--rel", type=float, nargs="+", default=[0.02, 0.1])
    ap.add_argument("--samples", type=int, default=256)
    ap.add_argument("--noise", type=float, default=1e-6,
                    help="rad (0.01 count: pendulum); 0: the spec's criterion only (a spec "
                         "whose variants already average a noise)")
    ap.add_argument("--seeds", type=int, default=8)
    args = ap.parse_args(argv)
    s = search_run.load_search_spec(args.spec)
    problem, _ = search_run.build_problem(s)
    criteria = [("spec's", problem)]
    if args.noise > 0:
        criteria.append(("noise-averaged",
                         perturbed_problem(s, problem, args.noise, args.seeds, "float64")))
        print(f"noise-averaged: {criteria[1][1].n_variants} variants ({args.seeds} draws of "
              f"{args.noise:g} rad a variant)")
    print(f"{args.spec}: {problem.n_variants} variants; {args.samples} points a box")
    print("| point | criterion | box | at point | min | p10 | median |")
    print("|---|---|---|---:|---:|---:|---:|")
    for label, group, params in points(s, problem, args.baselines):
        for name, prob in criteria:
            for rel in args.rel:
                t = time.time()
                c, lo, p10, med = spread(prob, group, params, rel, args.samples,
                                         np.random.default_rng(0))
                print(f"| {label} ({S.group_name(group)}) | {name} | +-{100 * rel:g} % | {c:.6g} | "
                      f"{lo:.6g} | {p10:.6g} | {med:.6g} |  [{time.time() - t:.0f} s]", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
