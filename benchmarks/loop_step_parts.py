"""What each part of the robot's control period costs inside `rollout.loop_step`.

`stage_costs.py` times each stage alone. This script times the whole period and the
same period with parts removed (the plant step replaced by a trivial update of the
state; the recorded cable tensions by zeros), alternating the variants in one process
(median of `--repeats` rounds), so a part's cost in context is a difference of two
whole periods. It also counts, for each stage and the period, the arithmetic
operations in the jaxpr against those in XLA's fused HLO (re-fusion recomputes cheap
chains in every fusion that needs them) and the number of fusions.

Usage:
  taskset -c 1 python benchmarks/loop_step_parts.py --batch 512   # one pinned core
  JAXMPC_SMOKE=1 JAX_PLATFORMS=cpu python benchmarks/loop_step_parts.py
"""

from __future__ import annotations

import argparse
import collections
import re
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))

import stage_costs  # noqa: E402
from _bench import SMOKE, batched_scenario, device_line  # noqa: E402

from jaxmpc import rollout as ro  # noqa: E402

ARITH_JAXPR = ("mul", "add", "sub", "div", "sqrt", "max", "min", "neg", "abs", "select_n")
ARITH_HLO = ("multiply", "add", "subtract", "divide", "sqrt", "maximum", "minimum", "negate",
             "abs", "select")


def _variants(cfg: ro.LoopConfig) -> dict:
    """name -> loop_step stage function (stage_costs' signature) with parts removed."""
    plant = ro.plant_functions(cfg)
    no_step = lambda p, st, tq, dt: st._replace(velocity=st.velocity + tq[:3])  # noqa: E731
    no_tensions = lambda p, st, tq: jnp.zeros(6, tq.dtype) + tq[0]  # noqa: E731
    apart = plant._replace(step_with_tensions=None)  # the step and the tensions separately
    plants = {"period": plant, "period, tensions apart": apart,
              "without tensions": apart._replace(tensions=no_tensions),
              "without plant step": apart._replace(step=no_step),
              "without both": apart._replace(step=no_step, tensions=no_tensions)}
    return {k: stage_costs.loop_step_stage(cfg, v) for k, v in plants.items()}


def _arith_jaxpr(jaxpr, counts=None) -> collections.Counter:
    counts = collections.Counter() if counts is None else counts
    for e in jaxpr.eqns:
        if str(e.primitive) in ARITH_JAXPR:
            counts[str(e.primitive)] += 1
        for v in e.params.values():
            sub = getattr(v, "jaxpr", v)
            if hasattr(sub, "eqns"):
                _arith_jaxpr(sub, counts)
    return counts


def _counts(f, sc, x) -> tuple[int, int, int]:
    """(jaxpr arithmetic, fused-HLO arithmetic, fusions) of one evaluation (loop bodies once)."""
    dt = sc.model.mass.dtype
    g = lambda s, xx: f(s, xx, jnp.zeros((), dt))  # noqa: E731
    one = jax.tree_util.tree_map(lambda a: a[0], (sc, x))
    n_jaxpr = sum(_arith_jaxpr(jax.make_jaxpr(g)(*one).jaxpr).values())
    txt = jax.jit(jax.vmap(g)).lower(sc, x).compile().as_text()
    n_hlo = len(re.findall(r" (?:" + "|".join(ARITH_HLO) + r")\(", txt))
    return n_jaxpr, n_hlo, len(re.findall(r"fusion[.0-9]* = ", txt))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batch", type=int, default=32 if SMOKE else 512)
    ap.add_argument("--inner", type=int, default=2 if SMOKE else 10)
    ap.add_argument("--repeats", type=int, default=2 if SMOKE else 7)
    ap.add_argument("--no-counts", dest="counts", action="store_false")
    args = ap.parse_args()
    cfg = ro.LoopConfig(plant="cable_robot", task="position", controller="mpc", duration=0.2)
    sc = batched_scenario(ro.default_scenario(cfg), args.batch)
    x = stage_costs._inputs(cfg, sc)
    n = args.batch * args.inner
    print(device_line())
    print(f"robot position MPC, batch {args.batch}, {args.inner} periods per call, "
          f"{args.repeats} alternating rounds, medians")
    exes = {k: stage_costs._timed(f, args.inner).lower(sc, x).compile()
            for k, f in _variants(cfg).items()}
    times = collections.defaultdict(list)
    for _ in range(args.repeats):
        for k, e in exes.items():
            t = time.perf_counter()
            jax.block_until_ready(e(sc, x))
            times[k].append(time.perf_counter() - t)
    us = {k: 1e6 * float(np.median(v)) / n for k, v in times.items()}
    print(f"\n{'variant':22s} {'us/v-step':>10s}")
    for k, v in us.items():
        print(f"{k:22s} {v:10.3f}")
    apart = us["period, tensions apart"]
    print(f"in context (tensions apart): plant step {apart - us['without plant step']:.3f} us, "
          f"tensions {apart - us['without tensions']:.3f} us, the rest (encoder, FK, terms, "
          f"law, glue) {us['without both']:.3f} us; the tensions from the step's first "
          f"evaluation cost {us['period'] - us['without tensions']:.3f} us")
    if args.counts:
        print(f"\n{'stage':10s} {'jaxpr arith':>12s} {'fused arith':>12s} {'ratio':>6s} "
              f"{'fusions':>8s}")
        for name, f in stage_costs._stages(cfg).items():
            a, b, c = _counts(f, sc, x)
            print(f"{name:10s} {a:12d} {b:12d} {b / max(a, 1):6.2f} {c:8d}")


if __name__ == "__main__":
    main()
