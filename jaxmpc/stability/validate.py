"""The simulation check of a stability map: the nonlinear rollout of the same
variants (a hold of the operating point, or the spec's trajectory), and how often
it agrees with the prediction rho > 1 (see "The check" in `jaxmpc.stability`)."""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxmpc import rollout as ro
from jaxmpc import sweep
from jaxmpc.stability import points
from jaxmpc.stability.map import group_key, jobs, row_columns
from jaxmpc.stability.spec import StabilityConfig, ValidationConfig


def hold_reference(cfg: ro.LoopConfig, reference, scfg: StabilityConfig):
    """The operating point as a rollout reference."""
    return points.get(cfg.plant).hold_reference(reference, scfg.speed_for(cfg))


def _summary(m: ro.Metrics, limit) -> dict:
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
                tail_swing=jnp.max(jnp.max(tail, axis=0) - jnp.min(tail, axis=0)))


def validate(spec: sweep.SweepSpec, scfg: StabilityConfig = StabilityConfig(),
             vcfg: ValidationConfig = ValidationConfig(), *, chunk_size: int | None = None,
             progress: bool = False):
    """Runs the nonlinear rollout (`rollout.rollout`, vmapped) for every
    (variant, controller, quantize) and returns (DataFrame, seconds).

    Columns: the axis values, controller, quantize, diverged (Metrics.diverged
    at the bound), saturated_frac (the fraction of the second half's steps in
    which some |u| is at the current limit), max_error,
    rms_du, min_tension, tail_swing (peak-to-peak of the tracked signal over
    the second half of the run, worst joint), unstable_observed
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
                                        traces=True, error_bound=bound).replace(duration=duration)
                base = sweep.base_scenario(spec, cfg)

                def one(v, cfg=cfg, base=base):
                    sc = sweep.build_scenario(spec, cfg, base, v)
                    if vcfg.mode == "hold":
                        sc = sc._replace(reference=hold_reference(cfg, sc.reference, scfg))
                    sc = sc._replace(sensor=sc.sensor._replace(
                        noise_std=jnp.maximum(sc.sensor.noise_std, vcfg.noise_std)))
                    return _summary(ro.rollout(cfg, sc), sc.model.current_limit)

                fns[key] = jax.jit(jax.vmap(one))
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


__all__ = ["agreement_table", "confusion", "hold_reference", "validate"]
