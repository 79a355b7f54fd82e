"""The robot closed loop on one CPU split into 1, 2, 4, ... XLA devices, one process.

`jaxmpc.core.devices.split_cpu` asks XLA for `max(--devices)` CPU devices; each row
shards the same batch (position MPC, FK, terms, RK4 x 2, float32) over the first k
of them, as `jaxmpc sweep` shards its chunks. The rows are timed in alternation,
`--repeats` rounds (medians, and the best round), so a change of load hits every
row alike. The last column is the largest relative difference of any variant's
summed squared error from the one-device run: splitting changes how XLA vectorises
a shorter batch, not the arithmetic of a variant (round-off only).

Usage:
  python benchmarks/cpu_devices.py                       # batch 2048, 1 2 4 8 devices
  python benchmarks/cpu_devices.py --batch 8192 --devices 1 4
  JAXMPC_SMOKE=1 python benchmarks/cpu_devices.py
"""

from __future__ import annotations

import argparse
import sys
import time
from functools import partial
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))

from _bench import SMOKE, batched_scenario, device_line  # noqa: E402

from jaxmpc import rollout as ro  # noqa: E402
from jaxmpc.core.devices import split_cpu  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batch", type=int, default=64 if SMOKE else 2048)
    ap.add_argument("--devices", type=int, nargs="*", default=[1, 2, 4, 8])
    ap.add_argument("--periods", type=int, default=10 if SMOKE else 150)
    ap.add_argument("--repeats", type=int, default=2 if SMOKE else 9)
    args = ap.parse_args()
    have = split_cpu(max(args.devices))
    counts = [k for k in args.devices if k <= have and args.batch % k == 0]
    print(device_line())
    print(f"robot position MPC, batch {args.batch}, {args.periods} periods, float32; "
          f"{args.repeats} alternating rounds")
    cfg = ro.LoopConfig(plant="cable_robot", task="position", controller="mpc",
                        duration=args.periods * 2e-3)
    base = batched_scenario(ro.default_scenario(cfg), args.batch)
    runs = {}
    for k in counts:
        mesh = jax.sharding.Mesh(np.asarray(jax.devices()[:k]), ("variants",))
        sc = jax.device_put(base, jax.sharding.NamedSharding(
            mesh, jax.sharding.PartitionSpec("variants")))
        f = jax.jit(jax.vmap(partial(ro.rollout, cfg)))
        t = time.perf_counter()
        sse = np.asarray(jax.block_until_ready(f(sc)).sse)
        runs[k] = (f, sc, sse, time.perf_counter() - t)
    times = {k: [] for k in runs}
    for _ in range(args.repeats):
        for k, (f, sc, _, _) in runs.items():
            t = time.perf_counter()
            jax.block_until_ready(f(sc))
            times[k].append(time.perf_counter() - t)
    work = args.batch * cfg.n_steps
    one = runs[counts[0]][2]
    print()
    print(f"{'devices':>7} {'median v-steps/s':>17} {'best v-steps/s':>15} {'vs first':>9} "
          f"{'first call [s]':>15} {'max rel. diff':>14}")
    for k, (_, _, sse, first) in runs.items():
        med, best = work / np.median(times[k]), work / np.min(times[k])
        ref = work / np.median(times[counts[0]])
        diff = float(np.max(np.abs(sse - one) / np.maximum(np.abs(one), 1e-30)))
        print(f"{k:>7} {med:>17.3e} {best:>15.3e} {med / ref:>9.2f} {first:>15.1f} {diff:>14.1e}")


if __name__ == "__main__":
    main()
