"""The static settings of a tuning problem: loss weights, objective, what is tuned,
the optimiser (hashable: they are the jit cache key)."""

from __future__ import annotations

import inspect
from dataclasses import dataclass
from typing import Any, Callable

import optax

from jaxmpc.rollout import LoopConfig

GAIN_NAMES = ("kp", "ki", "kd", "tau_f", "kb")
TUNABLE = GAIN_NAMES + ("hp",)
OBJECTIVES = ("mean", "cvar")
SCHEDULES = ("constant", "cosine")
DTYPES = ("float32", "float64")


# ------------------------------------------------------------------ settings


@dataclass(frozen=True)
class LossWeights:
    """Weights of the per-variant loss (hashable; static under jit).

    Attributes:
      sse: weight of Metrics.sse [1/rad^2 or 1/(rad/s)^2 of the result].
      current: weight of sum_j rms_current_j^2 [1/A^2].
      du: weight of sum_j rms_du_j^2 [1/A^2].
      overshoot: weight of sum_j overshoot_j^2.
      divergence_penalty: added to a diverged variant's loss; None = the
        automatic bound sse * n_steps * n_joints * bound^2.
    """

    sse: float = 1.0
    current: float = 0.0
    du: float = 0.0
    overshoot: float = 0.0
    divergence_penalty: float | None = None

    def penalty(self, cfg: LoopConfig) -> float:
        if self.divergence_penalty is not None:
            return float(self.divergence_penalty)
        return max(self.sse, 1.0) * cfg.n_steps * cfg.n_joints * cfg.bound**2

    def describe(self) -> str:
        terms = [f"{self.sse:g}*sse"]
        for name, label in (("current", "sum rms_current^2"), ("du", "sum rms_du^2"),
                            ("overshoot", "sum overshoot^2")):
            w = getattr(self, name)
            if w:
                terms.append(f"{w:g}*{label}")
        return " + ".join(terms)


@dataclass(frozen=True)
class Objective:
    """How variant losses combine: kind "mean" or "cvar" (mean of the worst
    `alpha` fraction, 0 < alpha <= 1)."""

    kind: str = "mean"
    alpha: float = 0.25

    def __post_init__(self):
        if self.kind not in OBJECTIVES:
            raise ValueError(f"objective.kind: got {self.kind!r}; expected one of {OBJECTIVES}")
        if not (isinstance(self.alpha, (int, float)) and 0 < self.alpha <= 1):
            raise ValueError(f"objective.alpha: got {self.alpha!r}; expected a number in (0, 1]")


@dataclass(frozen=True)
class Layout:
    """Which parameters are tuned (static): names from TUNABLE, per joint or shared."""

    names: tuple[str, ...]
    per_joint: bool
    n_joints: int

    @property
    def gains(self) -> tuple[str, ...]:
        return tuple(n for n in self.names if n != "hp")

    @property
    def tunes_hp(self) -> bool:
        return "hp" in self.names


@dataclass(frozen=True)
class OptimizerSpec:
    """An optax transformation by name (or a GradientTransformation), built as

        apply_if_finite(chain(clip_by_global_norm(clip_norm), optimiser, schedule))

    `optax.apply_if_finite` skips an update whose gradient is not finite (the
    parameters and the inner state are kept); `clip_norm` None or 0 disables the
    clipping; `schedule` "cosine" scales every update by
    `optax.cosine_decay_schedule(1, steps)` of the number of updates applied (a
    cosine learning-rate decay, for optimisers whose update is proportional to
    the learning rate). `reject_factor` is the divergence guard's (see
    `optimize._step`; inf disables the objective test, not the divergence test)."""

    name: Any = "adam"
    clip_norm: float | None = 1.0
    options: tuple[tuple[str, Any], ...] = ()
    reject_factor: float = 3.0
    schedule: str = "constant"
    steps: int = 1

    def build(self, learning_rate=1.0) -> optax.GradientTransformation:
        """The transformation. The learning rate is injected into the optax state
        (`optax.inject_hyperparams`), so it is data: changing it does not
        recompile. Only `init` reads `learning_rate`; `update` reads the state."""
        if isinstance(self.name, str):
            options = dict(self.options)
            static = tuple(k for k, v in options.items() if isinstance(v, bool))
            tx = optax.inject_hyperparams(optax_constructor(self.name), static_args=static)(
                learning_rate=learning_rate, **options)
        else:
            tx = self.name
        parts = [optax.clip_by_global_norm(self.clip_norm)] if self.clip_norm else []
        parts.append(tx)
        if self.schedule == "cosine":
            parts.append(optax.scale_by_schedule(
                optax.cosine_decay_schedule(1.0, max(int(self.steps), 1))))
        # Never let a non-finite update through, however many come in a row.
        return optax.apply_if_finite(optax.chain(*parts), max_consecutive_errors=2**30)


def optax_constructor(name: str, field: str = "optimizer.name") -> Callable:
    ctor = getattr(optax, name, None) if isinstance(name, str) and not name.startswith("_") else None
    if ctor is None or not callable(ctor):
        raise ValueError(f"{field}: got {name!r}; expected the name of an optax optimiser "
                         "(e.g. 'adam', 'adamw', 'sgd', 'lion')")
    try:
        params = inspect.signature(ctor).parameters
    except (TypeError, ValueError):
        params = {}
    if "learning_rate" not in params:
        raise ValueError(f"{field}: got {name!r}; optax.{name} takes no learning_rate "
                         "(expected an optimiser such as 'adam', 'sgd', 'lion')")
    return ctor


@dataclass(frozen=True)
class Setup:
    """Everything static about one tuning problem (the jit cache key)."""

    cfg: LoopConfig
    layout: Layout
    weights: LossWeights
    objective: Objective
    optimizer: OptimizerSpec
    constraints: Any = None  # jaxmpc.tuning.constraints.Constraints or None (rejection test)
