"""How thin are the shipped robot files' constraints? Their check on the tuning
variants (objective, min cable tension per variant, feasibility) in float64 and float32,
each without noise and with a sub-count encoder noise (1e-7 rad = 1.3e-4 counts, 8 seeds a
variant) that only moves which quantiser level a reading lands on.

Usage: python benchmarks/tension_margin.py   (about 15 minutes on 2 CPU cores)
       python benchmarks/tension_margin.py --noise 7.67e-6 --seeds 4 --dtypes float64
           # 0.01 count, 4 draws a payload: the noise-averaged criterion's variants
       python benchmarks/tension_margin.py --noise 7.67e-6 --seeds 8 --seed 1 --dtypes float64
           # 8 draws the search never saw (variant seed 1)
       python benchmarks/tension_margin.py --files PID.toml MPC.toml ...
           # other gains files (a search's tuned.toml) in place of the shipped pair
       python benchmarks/tension_margin.py --task velocity ...
           # the robot velocity pair (default: position)
"""
import argparse
import dataclasses
import sys
import time
from pathlib import Path

import jax
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from jaxmpc import rollout as ro  # noqa: E402
from jaxmpc import variants  # noqa: E402
from jaxmpc.core.pytree import cast  # noqa: E402
from jaxmpc.tuning import search as S  # noqa: E402
from jaxmpc.tuning import search_run  # noqa: E402
from jaxmpc.tuning.evaluate import variants_from_spec  # noqa: E402
from challenge_shipped import SPECS as PROBLEM_SPECS, shipped_point  # noqa: E402

SPECS = {task: tuple(PROBLEM_SPECS[f"robot_{task}_{c}"] for c in ("pid", "mpc"))
         for task in ("position", "velocity")}  # task -> the (PID, MPC) specs checked
NOISE = 1e-7  # rad: 1.3e-4 encoder counts


def perturbed_problem(s: dict, problem0: S.Problem, noise: float, seeds: int,
                      dtype: str, seed: int | None = None) -> S.Problem:
    """The spec's tuning problem with every variant read by encoders with `noise` rad of
    Gaussian noise, `seeds` draws a variant from variant seed `seed` (None: the spec's;
    another seed gives draws the search never saw), in `dtype` (noise 0: the spec's own
    variants). Same ranges, groups, loss, objective and constraints."""
    spec = s["spec"]
    vs = spec.variants
    cfg = spec.cfg.replace(sensor_noise=noise > 0 or spec.cfg.sensor_noise)
    if noise:
        vs = variants.VariantSpec(vs.plant, {**vs.grid, "sensor.noise_std": (noise,)},
                                  vs.random, seeds, vs.seed if seed is None else seed)
    base = cast(ro.default_scenario(cfg, seed=vs.seed), jnp.dtype(dtype))
    batch, _ = variants_from_spec(cfg, vs, base)
    # These draws are the check here: the spec's held-out one (Constraints.holdout) is not run.
    return S.Problem(cfg, batch, problem0.space, problem0.groups, problem0.loss,
                     problem0.objective, dataclasses.replace(problem0.constraints, holdout=False),
                     problem0.fixed)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--noise", type=float, default=NOISE,
                    help=f"encoder noise std [rad] (default {NOISE:g}: 1.3e-4 counts)")
    ap.add_argument("--seeds", type=int, default=8, help="noise draws a variant (default 8)")
    ap.add_argument("--seed", type=int, default=None,
                    help="variant seed of the noisy draws (default: the spec's own)")
    ap.add_argument("--dtypes", nargs="+", default=["float64", "float32"],
                    choices=["float64", "float32"])
    ap.add_argument("--task", choices=sorted(SPECS), default="position",
                    help="which robot pair (default: position)")
    ap.add_argument("--files", nargs=2, metavar=("PID", "MPC"), default=(None, None),
                    help="gains files checked in place of the shipped pair")
    args = ap.parse_args(argv)
    if not args.noise > 0 or args.seeds < 1:
        ap.error(f"--noise must be > 0 rad (got {args.noise}) and --seeds >= 1 (got {args.seeds})")
    for spec_path, gains_path in zip(SPECS[args.task], args.files):
        s = search_run.load_search_spec(spec_path)
        problem0, _ = search_run.build_problem(s)
        params, group, path = shipped_point(s, problem0, gains_path)
        for dtype in args.dtypes:
            for noise in (0.0, args.noise):
                t = time.time()
                prob = perturbed_problem(s, problem0, noise, args.seeds, dtype, args.seed)
                ch = S.check(prob, group, params)
                mt = np.asarray(ch.min_tension)
                print(f"{path.name} {dtype} noise {noise:g}: min tension per variant "
                      f"{np.array2string(mt, precision=3)} N (min {mt.min():.3f}); objective "
                      f"{ch.objective:.6g}; feasible {ch.feasible}; below the floor "
                      f"{int(np.sum(mt < prob.constraints.tension_floor))}, pushing "
                      f"{int(np.sum(mt < 0))} of {mt.size}  [{time.time() - t:.0f} s]",
                      flush=True)


if __name__ == "__main__":
    main()
