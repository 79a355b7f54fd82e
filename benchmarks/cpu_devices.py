"""The robot closed loop on one CPU split into 1, 2, 4, ... XLA devices, each device's
rows in slices of 0 (one vmap), 128, 256, ... (`jaxmpc.core.batching`).

Each device count runs in its own process (`jaxmpc.core.devices.split_cpu(k)`, as
`jaxmpc sweep` starts): in one process with 8 devices, a batch on 1 of them ran at
half the speed of a 1-device process, so the counts cannot share a process. The
processes run in alternation, `--rounds` rounds, each timing `--repeats` runs of
the same batch (position MPC, FK, terms, RK4 x 2, float32, no noise draws) sharded
over its devices as a sweep runs it (`batching.batched_program`); the compile cache
makes every round after the first cheap. Prints the
median and best rate per count and the largest relative difference of any
variant's summed squared error from the one-device run (splitting changes how XLA
vectorises a shorter batch, not the arithmetic of a variant: round-off only).

`--flags` adds XLA:CPU option sets (each a string of options without their leading
"--", "" = defaults: argparse would read "--x" as its own option); every
device count runs under each, in the same alternation, so an option that changes the
arithmetic shows in the last column.

Usage:
  python benchmarks/cpu_devices.py                       # batch 2048, 1 2 4 8 devices
  python benchmarks/cpu_devices.py --devices 1 2 4 --widths 0 128 256
  python benchmarks/cpu_devices.py --x64 --devices 1 2 --widths 0 256   # the tuner's precision
  python benchmarks/cpu_devices.py --batch 8192 --devices 1 4
  python benchmarks/cpu_devices.py --devices 2 4 --flags "" xla_cpu_use_thunk_runtime=false
  JAXMPC_SMOKE=1 python benchmarks/cpu_devices.py
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from functools import partial
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))

from _bench import SMOKE  # noqa: E402


def worker(k: int, width: int, batch: int, periods: int, repeats: int, out: str,
           x64: bool = False) -> None:
    """One process: k devices, slices of `width` rows (0: one vmap a device), float64 with
    `x64`; writes {seconds: [...], sse: [...]} to `out`."""
    from jaxmpc.core.devices import split_cpu

    split_cpu(k)
    import jax

    jax.config.update("jax_enable_x64", x64)

    from _bench import batched_scenario
    from jaxmpc import rollout as ro
    from jaxmpc.core.batching import batched_program
    from jaxmpc.core.cache import enable_compile_cache
    from jaxmpc.sweep import variant_sharding

    enable_compile_cache()
    cfg = ro.LoopConfig(plant="cable_robot", task="position", controller="mpc",
                        duration=periods * 2e-3, sensor_noise=False)
    sharding = variant_sharding()
    sc = jax.device_put(batched_scenario(ro.default_scenario(cfg), batch), sharding)
    f = batched_program(partial(ro.rollout, cfg), sharding, width or None)
    sse = np.asarray(jax.block_until_ready(f(sc)).sse)
    seconds = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(f(sc))
        seconds.append(time.perf_counter() - t)
    Path(out).write_text(json.dumps({"seconds": seconds, "sse": sse.tolist(),
                                     "work": batch * cfg.n_steps, "devices": len(jax.devices())}))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batch", type=int, default=64 if SMOKE else 2048)
    ap.add_argument("--devices", type=int, nargs="*", default=[1, 2, 4, 8])
    ap.add_argument("--periods", type=int, default=10 if SMOKE else 150)
    ap.add_argument("--widths", type=int, nargs="*", default=[0],
                    help="rows a slice on each device (0: one vmap a device)")
    ap.add_argument("--flags", nargs="*", default=[""], help="XLA_FLAGS option sets")
    ap.add_argument("--rounds", type=int, default=1 if SMOKE else 3)
    ap.add_argument("--repeats", type=int, default=1 if SMOKE else 3)
    ap.add_argument("--x64", action="store_true", help="float64 (the tuner's precision)")
    ap.add_argument("--worker", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--worker-width", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--worker-out", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        return worker(args.worker, args.worker_width, args.batch, args.periods, args.repeats,
                      args.worker_out, args.x64)
    counts = [k for k in args.devices if args.batch % k == 0]
    configs = [(k, w, f) for f in args.flags for k in counts for w in args.widths]
    cores = len(os.sched_getaffinity(0))
    print(f"robot position MPC, batch {args.batch}, {args.periods} periods, "
          f"{'float64' if args.x64 else 'float32'}, {cores} "
          f"cores; one process per device count, {args.rounds} alternating rounds x "
          f"{args.repeats} runs")
    seconds = {c: [] for c in configs}
    sse, work = {}, 0
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(args.rounds):
            for i, (k, w, flags) in enumerate(configs):
                out = Path(tmp) / f"{i}.json"
                options = " ".join("--" + o.lstrip("-") for o in flags.split())
                env = dict(os.environ, XLA_FLAGS=" ".join(
                    x for x in (os.environ.get("XLA_FLAGS", ""), options) if x))
                subprocess.run([sys.executable, __file__, "--worker", str(k), "--worker-width",
                                str(w), "--worker-out",
                                str(out), "--batch", str(args.batch), "--periods",
                                str(args.periods), "--repeats", str(args.repeats),
                                *(["--x64"] if args.x64 else [])], check=True,
                               stderr=subprocess.DEVNULL, env=env)
                r = json.loads(out.read_text())
                seconds[k, w, flags] += r["seconds"]
                sse[k, w, flags], work = np.asarray(r["sse"]), r["work"]
    one = sse[configs[0]]
    ref = work / np.median(seconds[configs[0]])
    print()
    print(f"{'devices':>7} {'slices':>7} {'median v-steps/s':>17} {'best v-steps/s':>15} "
          f"{'vs first':>9} {'max rel. diff':>14}  XLA flags")
    for c in configs:
        k, w, flags = c
        med, best = work / np.median(seconds[c]), work / np.min(seconds[c])
        diff = float(np.max(np.abs(sse[c] - one) / np.maximum(np.abs(one), 1e-30)))
        print(f"{k:>7} {w or 'vmap':>7} {med:>17.3e} {best:>15.3e} {med / ref:>9.2f} "
              f"{diff:>14.1e}  {flags or '(defaults)'}")


if __name__ == "__main__":
    main()
