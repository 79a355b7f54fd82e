"""Gradient-based autotuning through the differentiable closed loop (optax).

The paper tuned its PID "by minimizing the square norm of the error of the
motors summed over the entire trajectories". `tune` does that by gradient
descent through `jaxmpc.rollout.rollout`, over a batch of plant variants, from
many starts at once.

Loss of one variant (a scalar, never NaN):
    L = w_sse * sse + w_current * sum_j rms_current_j^2 + w_du * sum_j rms_du_j^2
        + w_overshoot * sum_j overshoot_j^2                       (not diverged)
    L = (the same, over the steps before divergence) + P           (diverged)
with `Metrics.sse` the paper's criterion (summed squared joint tracking error
[rad^2 or (rad/s)^2]). The default divergence penalty is
P = max(w_sse, 1) * n_steps * n_joints * bound^2: at least the largest sse a
run that stays inside the divergence bound can reach, so a diverged variant
scores worse than any surviving one. A diverged variant contributes its
penalty to the objective but no gradient (the gradient of its truncated sse
points the wrong way: diverging earlier lowers it).

Objective over a batch of N variants (payloads, model mismatch, noise seeds):
the mean, or CVaR_alpha, the mean of the worst alpha-fraction of the losses
(exact discrete form: the sorted losses weighted min(1, max(0, alpha N - j))
/ (alpha N), j = 0, 1, ... from the worst; alpha = 1 is the mean, alpha <= 1/N
the worst variant).

Parameterisation (the optimiser sees `theta`, a dict of arrays):
    kp, ki, kd = exp(theta["log_kp"]), ...          per joint (n,) or shared (1,)
    tau_f = exp(theta["log_tau_f"])                  derivative filter [s]
    Hp = 1 + exp(theta["log_hp_minus_1"])            real horizon of the closed-form MPC
Log-gains keep the gains positive and make Adam's steps relative. A tuned gain
that starts at exactly 0 starts instead at a small floor (kd: kp Ts, tau_f: Ts,
ki: kp x 1 s^-1, kp: 1e-3). Hp enters the closed-form laws only through P1,
P2, P3 (position) or 1 + 2 Hp (velocity), so it has a gradient; it is rounded
at the end and checked against an exhaustive sweep over the integers.

Multi-start: `starts` copies of theta run at once under `jax.vmap`; start 0
is the starting point itself, the others add N(0, spread^2) to its log-gains
(drawn from PRNGKey(seed)). Each start keeps its best evaluated point; the
best over starts is returned. The learning rate lives in the optax state
(`optax.inject_hyperparams`), so changing it does not recompile.

Gradients: reverse mode. Per variant, `jax.value_and_grad` under `jax.vmap`;
a non-finite per-variant gradient is dropped (counted in `dropped_gradients`);
the variants' gradients are combined with the objective's weights
(d objective / d L_i), so the mean and CVaR get the exact gradient. If the
combined gradient of a start is still not finite, that start skips the step
(`optax.apply_if_finite`: its parameters and optimiser state are kept; counted
in `skipped_steps`).
Clipping (`optax.clip_by_global_norm`) precedes the optimiser; float64 is an
option (`dtype`). Quantised encoders (`LoopConfig.quantize=True`) pass the
gradient straight through (`jaxmpc.sensors.quantize`).

Divergence guard: a step that lands where more variants diverge than at the
start's best point, or where the objective exceeds `reject_factor` (3) x its
best, is undone: the start returns to its best point and halves its step
scale (`rejected_steps`). Without it, Adam walks off the stability cliff that
bounds the aggressive gains the sse prefers, and stays there (a diverged
variant has no gradient).

Layout: `settings` (the static settings), `objective` (loss, aggregate,
gradient), `optimize` (the multi-start loop and `tune`), `evaluate` (metrics, H_p
sweeps, the tuning variants), `spec` and `run` (`jaxmpc tune SPEC`); `search`
(Sobol screening of every static group, then refinement by `tune`, issue 12),
`constraints` (rho at the hold, cable tension, divergence) and `search_run`
(`jaxmpc tune SPEC` for specs with a [search] table).

Memory (XLA temporaries of jit(grad(loss)) for one 500-step = 1 s robot
position rollout, from `compiled.memory_analysis()` of jit(grad(loss))):
                      no checkpoint   jax.checkpoint on the scan body
    PID, float32         11.7 MB          0.18 MB
    PID, float64         23.2 MB          0.30 MB
    MPC (real H_p), f32  16.2 MB          0.22 MB
    MPC (real H_p), f64  32.2 MB          0.36 MB
    PID, f32, 8 variants 92.9 MB          1.13 MB
It grows linearly in steps x variants x starts without checkpointing (the
residuals of every step are stored); with it, only the carry of every step is
stored and the body is recomputed in the backward pass (about one extra
forward pass). `tune` turns on `LoopConfig.checkpoint` by default.

Example:
    >>> from jaxmpc import rollout as R, tuning
    >>> cfg = R.LoopConfig(plant="pendulum", task="velocity", controller="pid", duration=1.0)
    >>> batch, table = tuning.make_variants(cfg, payloads=[0.0, 0.05, 0.1])
    >>> result = tuning.tune(cfg, batch, steps=50, starts=4, seed=0)
    >>> result.gains.kp, result.loss, result.initial_loss
"""

from jaxmpc.io.gains import read_gains as load_gains
from jaxmpc.tuning.evaluate import (MISMATCH_FIELDS, as_batch, best_horizon, best_unflagged,
                                    evaluate, evaluate_hp_grid, flagged, hp_sweep, make_variants,
                                    variants_from_spec)
from jaxmpc.tuning.objective import (aggregate, initial_parameters, objective_and_grad,
                                     objective_value, parameters_to_controls, variant_loss)
from jaxmpc.tuning.optimize import TrainState, TuneResult, tune
from jaxmpc.tuning.run import (add_tune_arguments, format_table, main_tune, result_gains,
                               run_tune_spec)
from jaxmpc.tuning.settings import (GAIN_NAMES, OBJECTIVES, SCHEDULES, TUNABLE, Layout,
                                    LossWeights, Objective, OptimizerSpec, Setup)
from jaxmpc.tuning.spec import TuneSpec, load_spec
from jaxmpc.tuning import constraints, search, search_run  # noqa: E402  (screen + refine)
from jaxmpc.tuning.constraints import Constraints
from jaxmpc.tuning.search import Budget, Problem, Range, screen, screen_rho
from jaxmpc.tuning.search import search as search_tune

__all__ = [
    "Budget", "Constraints", "Problem", "Range", "constraints", "screen", "screen_rho", "search",
    "search_run", "search_tune",
    "GAIN_NAMES", "Layout", "LossWeights", "MISMATCH_FIELDS", "OBJECTIVES", "Objective",
    "OptimizerSpec", "SCHEDULES", "Setup", "TUNABLE", "TrainState", "TuneResult", "TuneSpec",
    "add_tune_arguments", "aggregate", "as_batch", "best_horizon", "best_unflagged", "evaluate",
    "evaluate_hp_grid", "flagged",
    "format_table", "hp_sweep", "initial_parameters", "load_gains", "load_spec", "main_tune",
    "make_variants", "objective_and_grad", "objective_value", "parameters_to_controls",
    "result_gains", "run_tune_spec", "tune", "variant_loss", "variants_from_spec",
]
