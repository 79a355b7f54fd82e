"""A tuning problem: its search ranges, budget, static groups (used by `search`)."""


from __future__ import annotations

import dataclasses
import itertools
import math
from dataclasses import dataclass, field
from typing import Any

import jax
import numpy as np

from jaxmpc.rollout import LoopConfig, Scenario
from jaxmpc.tuning import constraints as cons
from jaxmpc.tuning.settings import LossWeights, Objective

PID_PARAMS = ("kp", "ki", "kd", "tau_f", "kb")
MPC_PARAMS = ("hp", "lam")
PID_STATIC = ("derivative", "anti_windup")
MPC_STATIC = ("reference", "disturbance", "Hc")


@dataclass(frozen=True)
class Range:
    """A search range [lo, hi]; `log` scale (default) or linear; `integer`
    rounds the screened values (H_p under laws that mask the horizon)."""

    lo: float
    hi: float
    log: bool = True
    integer: bool = False

    def __post_init__(self):
        if not (math.isfinite(self.lo) and math.isfinite(self.hi) and self.lo < self.hi):
            raise ValueError(f"range: got [{self.lo}, {self.hi}]; expected finite lo < hi")
        if self.log and self.lo <= 0:
            raise ValueError(f"range: got lo = {self.lo}; a log-scale range needs lo > 0")

    def from_unit(self, u: np.ndarray) -> np.ndarray:
        u = np.asarray(u, np.float64)
        if self.log:
            v = np.exp(np.log(self.lo) + u * (np.log(self.hi) - np.log(self.lo)))
        else:
            v = self.lo + u * (self.hi - self.lo)
        v = np.clip(v, self.lo, self.hi)
        return np.round(v) if self.integer else v

    def to_unit(self, v) -> np.ndarray:
        """The inverse of `from_unit` (before its rounding): v in this range -> [0, 1]."""
        v = np.asarray(v, np.float64)
        if self.log:
            return (np.log(v) - math.log(self.lo)) / (math.log(self.hi) - math.log(self.lo))
        return (v - self.lo) / (self.hi - self.lo)

    def at_edge(self, v: float, rel: float = 0.02) -> str | None:
        """'lo' / 'hi' when v lies within `rel` of the range (in its scale) of an edge."""
        if self.log:
            x = (math.log(max(v, 1e-300)) - math.log(self.lo)) / (math.log(self.hi) - math.log(self.lo))
        else:
            x = (v - self.lo) / (self.hi - self.lo)
        if x <= rel:
            return "lo"
        if x >= 1 - rel:
            return "hi"
        return None

    def shrink(self, centre: float, factor: float) -> "Range":
        """A box `factor` times as wide around centre, clipped to this range."""
        if self.log:
            half = 0.5 * factor * (math.log(self.hi) - math.log(self.lo))
            c = math.log(min(max(centre, self.lo), self.hi))
            lo, hi = math.exp(max(c - half, math.log(self.lo))), math.exp(min(c + half, math.log(self.hi)))
        else:
            half = 0.5 * factor * (self.hi - self.lo)
            lo, hi = max(centre - half, self.lo), min(centre + half, self.hi)
        if self.integer:
            lo, hi = math.floor(lo), math.ceil(hi)
            if hi <= lo:
                hi = lo + 1
        return Range(lo, hi, self.log, self.integer)


LOCAL_SEARCHES = ("box", "cmaes", "cmaes_starts")
"""The local searches of `Budget.local`."""


@dataclass(frozen=True)
class Budget:
    """Search effort (equal for the controllers being compared).

    Attributes:
      n_screen: Sobol candidates per static group (rounded up to a power of 2).
      top_k: refinement starts per refined group (the best feasible screened
        points).
      refine_groups: how many groups (ranked by their best feasible screened
        objective) are refined.
      steps: gradient steps per refinement.
      learning_rate, clip_norm, schedule: the optimiser's (Adam on log-gains).
      local_rounds: the local search of every refined group, before its gradient
        steps, in units of the group's screen: it evaluates local_rounds x n_screen
        candidates (0 = none).
      local: how. "box": successive Sobol screenings in a box `local_factor` times
        the range's width around the best point so far, halved every round (each
        round reuses the screen's compiled call). "cmaes": CMA-ES (the `cmaes`
        package) in the unit cube of the group's parameters, from its best
        feasible screened point with step `local_factor`, generations of
        `local_population` candidates (one compiled call each), restarted from the
        best point with half the step when it converges; infeasible points rank
        last. On a rugged loss (quantised encoders) it finds better points of the
        basin than the boxes for the same evaluations (docs/issue12_baselines.md),
        but every restart stays in the first basin. "cmaes_starts": `local_starts`
        CMA-ES runs share the evaluations, half from the distinct feasible screened
        points best first, the rest from seeded random means, infeasible points
        ranked by how far they break the constraints: it leaves the first basin.
      local_population: candidates per CMA-ES generation.
      local_starts: CMA-ES runs of "cmaes_starts".
      rho_check: "all" (rho of every screened candidate) or an integer: rho
        only for that many best candidates by loss.
    """

    n_screen: int = 1024
    top_k: int = 4
    refine_groups: int = 2
    steps: int = 30
    learning_rate: float = 0.1
    clip_norm: float = 1.0
    schedule: str = "cosine"
    local_rounds: int = 3
    local_factor: float = 0.15
    rho_check: Any = "all"
    local: str = "box"
    local_population: int = 16
    local_starts: int = 4

    def __post_init__(self):
        if self.local not in LOCAL_SEARCHES:
            raise ValueError(f"budget.local: got {self.local!r}; expected one of {LOCAL_SEARCHES}")
        if not (isinstance(self.local_population, int) and self.local_population >= 2):
            raise ValueError(f"budget.local_population: got {self.local_population!r}; "
                             "expected an integer >= 2")
        if not (isinstance(self.local_starts, int) and self.local_starts >= 1):
            raise ValueError(f"budget.local_starts: got {self.local_starts!r}; "
                             "expected an integer >= 1")

    def describe(self) -> dict:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class Problem:
    """One tuning problem.

    Attributes:
      cfg: the base LoopConfig (plant, task, controller, duration, quantize);
        each group overrides some of its static fields.
      batch: the tuning variants (a batched Scenario, `jaxmpc.tuning.make_variants`),
        in the dtype of the search.
      space: parameter name -> Range (PID: kp ki kd tau_f kb; MPC: hp lam).
      groups: static groups, each a dict of LoopConfig overrides
        (e.g. {"derivative": "error"}); () = the base cfg only.
      loss: LossWeights (the paper's criterion: sse).
      objective: Objective over the variants.
      constraints: jaxmpc.constraints.Constraints.
      fixed: parameter values that are not searched (e.g. {"kb": 0.0}).
      holdout: held-out variants (a batched Scenario, same dtype) on which the
        final check requires the constraints when `constraints.holdout`; never
        searched on. None: no held-out check.
    """

    cfg: LoopConfig
    batch: Scenario
    space: dict
    groups: tuple = ()
    loss: LossWeights = LossWeights()
    objective: Objective = Objective()
    constraints: cons.Constraints = cons.Constraints()
    fixed: dict = field(default_factory=dict)
    holdout: Scenario | None = None

    def __post_init__(self):
        if self.constraints.holdout and self.holdout is None:
            raise ValueError("constraints.holdout: got True without held-out variants "
                             "(Problem.holdout is None)")

    def __hash__(self):  # identity: a Problem holds arrays
        return id(self)

    def group_cfg(self, group: dict) -> LoopConfig:
        g = dict(group)
        return self.cfg.replace(traces=False, **g)

    def all_groups(self) -> tuple:
        return tuple(self.groups) or ({},)

    @property
    def n_variants(self) -> int:
        return int(jax.tree_util.tree_leaves(self.batch)[0].shape[0])

    @property
    def n_holdout(self) -> int:
        """Held-out variants the final check runs (0 without `constraints.holdout`)."""
        if not self.constraints.holdout:
            return 0
        return int(jax.tree_util.tree_leaves(self.holdout)[0].shape[0])


def group_name(group: dict) -> str:
    if not group:
        return "base"
    return ",".join(f"{k}={v}" for k, v in sorted(group.items(), key=lambda kv: kv[0]))


def expand_groups(static: dict) -> tuple:
    """All combinations of static choices {name: [values]}, as dicts (MPC:
    "preview" needs the closed forms, so combinations of preview with H_c set
    are dropped; H_c "none"/None is the closed form)."""
    names = sorted(static)
    out = []
    for combo in itertools.product(*(static[n] for n in names)):
        g = {n: (None if (n == "Hc" and v in ("none", None, 0)) else v) for n, v in zip(names, combo)}
        if g.get("reference") == "preview" and g.get("Hc") is not None:
            continue
        out.append(g)
    return tuple(out)


def active_params(problem: Problem, group: dict) -> tuple[str, ...]:
    """The searched parameters that matter in this group (kb only with
    back-calculation; lam only with the general solver, H_c set)."""
    cfg = problem.group_cfg(group)
    names = []
    for n in problem.space:
        if n == "kb" and cfg.anti_windup != "back_calculation":
            continue
        if n == "lam" and cfg.Hc is None:
            continue
        names.append(n)
    return tuple(names)


def hp_is_integer(cfg: LoopConfig) -> bool:
    """H_p is a mask (integer) under the preview and the general laws; a real
    number in the closed-form linear laws (P1, P2, P3 or 1 + 2 H_p)."""
    return cfg.controller == "mpc" and (cfg.reference == "preview" or cfg.Hc is not None)
