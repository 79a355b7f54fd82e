"""What an elementwise sine costs on this device: XLA's `jnp.sin` against NumPy's and
against the float32 sine in plain jnp arithmetic that the plants use
(`jaxmpc.core.fastmath.sin_poly32`: Cody-Waite reduction by pi/2, Cephes' sinf/cosf
polynomials), with each one's error in float32 ulps against a
float64 reference. Also tanh and exp, for scale.

Why: `benchmarks/plant_throughput.py` showed the JAX pendulum plant slower than NumPy at
batches >= 4,096 on a CPU while it used `jnp.sin`. Its RK4 evaluates sin(q) eight times a
control period; without the sine the same program ran about 12x faster. Its float32 path now
uses `sin_poly32` (jaxmpc.core.fastmath).

Usage: python benchmarks/trig_cost.py [--size 1048576]
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _bench import median_time  # noqa: E402
from jaxmpc.core.fastmath import sin_poly32  # noqa: E402


def _ulps(y, ref):
    ulp = np.spacing(np.abs(ref).astype(np.float32)).astype(np.float64)
    return np.abs(np.asarray(y, np.float64) - ref) / ulp


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=1 << 20, help="elements per call")
    args = ap.parse_args(argv)
    x = np.random.default_rng(0).uniform(-20.0, 20.0, args.size).astype(np.float32)
    xj = jnp.asarray(x)
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}; float32, {args.size:,} "
          "elements uniform in [-20, 20] rad; median of 21 calls")
    print(f"{'function':34s} {'ns/element':>10s} {'max ulp':>8s} {'mean ulp':>9s}")
    x64 = x.astype(np.float64)
    sin_ref, tanh_ref = np.sin(x64), np.tanh(x64)
    rows = [  # (name, function, its input: NumPy's own or the device's, float64 reference)
        ("sin: jnp.sin (XLA)", jax.jit(jnp.sin), xj, sin_ref),
        ("sin: NumPy", np.sin, x, sin_ref),
        ("sin: sin_poly32 (jnp arithmetic)", jax.jit(sin_poly32), xj, sin_ref),
        ("tanh: jnp.tanh (XLA)", jax.jit(jnp.tanh), xj, tanh_ref),
        ("tanh: NumPy", np.tanh, x, tanh_ref),
        ("exp: jnp.exp (XLA)", jax.jit(jnp.exp), xj, None),
        ("exp: NumPy", np.exp, x, None)]
    for name, f, arg, ref in rows:
        ns = 1e9 * median_time(f, arg, repeats=21)[0] / args.size
        if ref is None:
            print(f"{name:34s} {ns:10.2f} {'-':>8s} {'-':>9s}")
        else:
            e = _ulps(f(arg), ref)
            print(f"{name:34s} {ns:10.2f} {e.max():8.2f} {e.mean():9.3f}")

if __name__ == "__main__":
    main()
