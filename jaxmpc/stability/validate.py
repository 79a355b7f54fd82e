"""The simulation check of a stability map: the nonlinear rollout of the same
variants (a hold of the operating point, or the spec's trajectory), and how often
it agrees with the prediction rho > 1 (see "The check" in `jaxmpc.stability`).
With a kicked hold (`ValidationConfig.kick`) each run also reports the growth
rate of its free response (`growth_rate`), a number to set beside rho."""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxmpc import rollout as ro
from jaxmpc import sweep
from jaxmpc.stability import points
from jaxmpc.core.compile import compile_lowered
from jaxmpc.stability.map import group_key, jobs, row_columns
from jaxmpc.stability.spec import StabilityConfig, ValidationConfig


def hold_reference(cfg: ro.LoopConfig, reference, scfg: StabilityConfig, kick: float = 0.0):
    """The operating point as a rollout reference (kick > 0 [m]: the robot starts
    that far off its held pose; `ValidationConfig.kick`)."""
    return points.get(cfg.plant).hold_reference(reference, scfg.speed_for(cfg), kick)


GROWTH_BLOCK = 10
"""Steps per block of the envelope `growth_rate` fits (20 ms at 500 Hz): the
block maximum of |y_{k+1} - y_k| follows |lambda|^k of an oscillating mode
once a block spans half its period (f_osc >= 25 Hz at 500 Hz); slower
oscillations ripple the envelope, which the fit over many blocks averages."""
GROWTH_WINDOW = (1e-6, 1e4)
"""The envelope's usable range, relative to its first block (the kick): below,
the response nears rounding; above, it nears the current limit, where the
loop stops being linear. Only the first unbroken stretch of blocks inside it
is used, and of that only the later half (the faster modes have died out)."""
GROWTH_ROUNDING = 1e3
"""Blocks below GROWTH_ROUNDING * eps * max |y_0| are rounding, not response."""


def growth_rate(y: jax.Array, block: int = GROWTH_BLOCK) -> jax.Array:
    """The per-step growth factor of a free response y (T, n): exp of the
    least-squares slope of log max_j |y_{k+1} - y_k| (block maxima, see
    GROWTH_WINDOW), nan with fewer than 3 usable blocks. For a small
    perturbation of a linear(ised) loop x_{k+1} = J x_k it tends to rho(J).
    Differences, not y itself, so that a steady offset (the MPC's under an
    unmodelled load) drops out: (J - I) shares J's modes."""
    dy = jnp.max(jnp.abs(jnp.diff(y, axis=0)), axis=-1)
    nb = dy.shape[0] // block
    env = jnp.max(dy[: nb * block].reshape(nb, block), axis=1)
    floor = GROWTH_ROUNDING * jnp.finfo(y.dtype).eps * jnp.max(jnp.abs(y[0]))
    lo, hi = GROWTH_WINDOW
    inside = (env > jnp.maximum(lo * env[0], floor)) & (env < hi * env[0]) & jnp.isfinite(env)
    run = jnp.cumprod(inside[1:].astype(jnp.int32)).astype(bool)  # blocks 1.. unbroken
    n = jnp.sum(run)
    use = run & (jnp.arange(nb - 1) >= n // 2)
    w = use.astype(y.dtype)
    k = (jnp.arange(1, nb, dtype=y.dtype) + 0.5) * block
    logs = jnp.where(use, jnp.log(jnp.where(use, env[1:], 1.0)), 0.0)
    count = jnp.maximum(jnp.sum(w), 1.0)
    km, lm = jnp.sum(w * k) / count, jnp.sum(w * logs) / count
    slope = jnp.sum(w * (k - km) * (logs - lm)) / jnp.maximum(jnp.sum(w * (k - km) ** 2),
                                                               jnp.finfo(y.dtype).tiny)
    return jnp.where(jnp.sum(w) >= 3, jnp.exp(slope), jnp.nan)


def _summary(m: ro.Metrics, limit, kick: float = 0.0) -> dict:
    """What the check reads from one rollout (traces reduced inside the jit)."""
    tr = m.traces
    T = tr.y.shape[0]
    tail = tr.y[T // 2:]
    # Saturation in the second half only: a start-up transient may saturate a
    # stable loop (the pendulum spinning up to speed).
    at_limit = jnp.any(jnp.abs(tr.u[T // 2:]) >= limit * (1 - 1e-6), axis=-1)
    return dict(diverged=m.diverged, saturated_frac=jnp.mean(at_limit.astype(tr.u.dtype)),
                max_error=jnp.max(m.max_error), rms_du=jnp.mean(m.rms_du),
                min_tension=m.min_tension,
                tail_swing=jnp.max(jnp.max(tail, axis=0) - jnp.min(tail, axis=0)),
                growth=growth_rate(tr.y) if kick else jnp.full((), jnp.nan, tr.y.dtype))


def validate(spec: sweep.SweepSpec, scfg: StabilityConfig = StabilityConfig(),
             vcfg: ValidationConfig = ValidationConfig(), *, chunk_size: int | None = None,
             progress: bool = False):
    """Runs the nonlinear rollout (`rollout.rollout`, vmapped) for every
    (variant, controller, quantize) and returns (DataFrame, seconds).

    Columns: the axis values, controller, quantize, diverged (Metrics.diverged
    at the bound), saturated_frac (the fraction of the second half's steps in
    which some |u| is at the current limit), max_error,
    rms_du, min_tension, tail_swing (peak-to-peak of the tracked signal over
    the second half of the run, worst joint), growth (`growth_rate` of the
    run: with `vcfg.kick` > 0 and exact encoders, else nan), unstable_observed
    (diverged, or saturated_frac >= `vcfg.saturation_fraction`).
    """
    import pandas as pd

    duration = vcfg.duration or (2.0 if vcfg.mode == "hold" else spec.duration)
    bound = vcfg.error_bound if vcfg.error_bound is not None else spec.loop.get("error_bound")
    fns: dict = {}
    frames = []
    t0 = time.perf_counter()
    for quantize in vcfg.quantize:
        chunk, planned = jobs(spec, chunk_size)
        for job in planned:
            key = group_key(job, quantize)
            if key not in fns:
                cfg = sweep.loop_config(spec, job.controller, job.static, quantize=bool(quantize),
                                        traces=True, error_bound=bound,
                                        sensor_noise=spec.variants.has_noise or vcfg.noise_std > 0,
                                        ).replace(duration=duration)
                base = sweep.base_scenario(spec, cfg)

                def one(v, cfg=cfg, base=base):
                    sc = sweep.build_scenario(spec, cfg, base, v)
                    if vcfg.mode == "hold":
                        sc = sc._replace(reference=hold_reference(cfg, sc.reference, scfg,
                                                                  vcfg.kick))
                    sc = sc._replace(sensor=sc.sensor._replace(
                        noise_std=jnp.maximum(sc.sensor.noise_std, vcfg.noise_std)))
                    # The encoder's counts swamp a small kick: no growth rate when quantised.
                    kick = 0.0 if cfg.quantize else vcfg.kick
                    return _summary(ro.rollout(cfg, sc), sc.model.current_limit, kick)

                values = sweep.chunk_values(spec, job.padded(chunk))
                fns[key] = compile_lowered(jax.jit(jax.vmap(one)).lower(values),
                                           scfg.fast_compile)
            n = len(job.rows)
            out = fns[key](sweep.chunk_values(spec, job.padded(chunk)))
            out = {k: np.asarray(v)[:n] for k, v in out.items()}
            cols = row_columns(spec, job)
            cols.update(quantize=np.full(n, bool(quantize)), **out)
            cols["unstable_observed"] = out["diverged"] | (
                out["saturated_frac"] >= vcfg.saturation_fraction)
            frames.append(pd.DataFrame(cols))
            if progress:
                print(f"   rollout {job.controller} quantize={quantize} {job.static or ''}: "
                      f"{n} variants", flush=True)
    return pd.concat(frames, ignore_index=True), time.perf_counter() - t0


def confusion(pred, observed) -> dict:
    """Counts of (predicted unstable, observed) as a dict: tp (rho > 1 and
    observed), fp (rho > 1, not observed), fn (rho <= 1, observed), tn, and
    agreement = (tp + tn) / total."""
    pred, observed = np.asarray(pred, bool), np.asarray(observed, bool)
    tp = int(np.sum(pred & observed))
    fp = int(np.sum(pred & ~observed))
    fn = int(np.sum(~pred & observed))
    tn = int(np.sum(~pred & ~observed))
    return dict(tp=tp, fp=fp, fn=fn, tn=tn, agreement=(tp + tn) / max(tp + fp + fn + tn, 1))


def agreement_table(merged, observed: str = "unstable_observed"):
    """One confusion row per (controller, quantize) of a merged map/validation
    table (columns predicted_unstable, `observed`)."""
    import pandas as pd

    rows = []
    for (ctrl, q), g in merged.groupby(["controller", "quantize"], sort=True):
        rows.append(dict(controller=ctrl, quantize=bool(q), observed=observed,
                         **confusion(g["predicted_unstable"], g[observed])))
    return pd.DataFrame(rows)


def growth_table(merged):
    """Per (controller, quantize) of a merged map/validation table with a
    growth column: how many runs have a growth rate, max and median
    |growth - rho|, and how many fall on the other side of 1 than rho."""
    import pandas as pd

    rows = []
    for (ctrl, q), g in merged.groupby(["controller", "quantize"], sort=True):
        g = g[np.isfinite(g["growth"])]
        diff = np.abs(g["growth"] - g["rho"])
        rows.append(dict(controller=ctrl, quantize=bool(q), n=len(g),
                         max_abs_diff=float(diff.max()) if len(g) else float("nan"),
                         median_abs_diff=float(diff.median()) if len(g) else float("nan"),
                         other_side=int(np.sum((g["growth"] > 1) != (g["rho"] > 1)))))
    return pd.DataFrame(rows)


__all__ = ["GROWTH_BLOCK", "GROWTH_ROUNDING", "GROWTH_WINDOW", "agreement_table", "confusion",
           "growth_rate", "growth_table", "hold_reference", "validate"]
