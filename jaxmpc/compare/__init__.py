"""Pareto fronts of tracking error against smoothness, PID against MPC (issue 12, part B).

A single loss number hides the trade-off a controller makes: a loop can track
better by working its actuator harder. `jaxmpc compare SPEC` traces, for each
controller family (PID, MPC), the front of tracking error (RMS error over
joints and steps) against smoothness (RMS du: the RMS over joints of each
joint's RMS current increment), and states which family dominates where.

Method (equal effort for both families: the same number of Sobol candidates,
criterion, constraints, variants, window, start state and instant of
comparison):

  1. Screening. Per family, `n_screen` scrambled Sobol points split equally over
     its static groups (a group whose only parameter is an integer H_p keeps its
     distinct values, so it may screen fewer)
     (`jaxmpc.search.sobol`, the ranges of the spec, gains shared by the joints)
     run on every variant (the nominal ones and the distribution's, in one
     batch) in ONE compiled call: jit(vmap over candidates of vmap over variants
     of rollout), giving each candidate's per-variant sse, sum_j rms_du_j^2,
     min tension, divergence and settling. The spectral radius of every
     candidate on every variant is one more vmapped call (`constraints.rho_of`).
  2. Feasibility: the constraints of `jaxmpc.constraints` (rho <= 1 - margin,
     min tension >= floor, no divergence) on every variant of the front in
     question, and the window ending with the error settled in the band.
  3. Weighted fronts, vmapped over weights. For every weight w on du the loss
     of a candidate on a variant is sse + w * sum_j rms_du_j^2 (the paper's
     criterion plus `tuning.LossWeights.du`), aggregated over the variants
     (mean on the nominal set; CVaR_alpha over the distribution); one vmapped
     call gives the (W, K) objective matrix, and the feasible argmin of each
     row is what a tuner at that weight would pick from this screening. The
     chosen points trace the (convex part of the) front.
     Refinement (`refine_rounds` > 0): each round adds local Sobol candidates
     around every picked point, the same number per family per round
     (`refine_family`), and the picks are made again over all candidates.
  4. The empirical front: the non-dominated feasible candidates in
     (RMS du, RMS error), which also shows the non-convex parts.
  5. Verdict: along RMS du, which family reaches the lower error with at most
     that much du (`dominance`), as intervals.

Coordinates under CVaR: each axis is the CVaR_alpha over the distribution's
variants of that metric (the mean of its worst alpha fraction); each axis is a
tail statistic of its own, so a point need not be one variant's.

Spec (TOML; validated completely before anything compiles):

    [compare]
    plant = "cable_robot"           # or "pendulum"
    task = "position"               # or "velocity"
    duration = 3.0                  # s, the loss window (from the common start state)
    quantize = true
    dtype = "float32"
    du_weights = [0.0, 0.01, 0.1]   # weights on sum_j rms_du_j^2 [1/A^2], >= 0
    alpha = 0.25                    # CVaR level of the distribution front
    [reference]                     # pendulum only (omit: the paper's Fig. 2 steps)
    velocity_steps = [0.5, 1.0]     # rad/s
    step_duration = 0.25            # s
    [nominal]                       # a variant set (jaxmpc.variants vocabulary)
    seed = 0
    [nominal.grid]
    "payload.mass" = [0.0]
    [distribution]                  # the CVaR front (omit: nominal only)
    samples = 6
    seed = 0
    [distribution.random]           # payload unknown to the model; model errors
    "payload.mass" = {dist = "uniform", low = 0.0, high = 0.3}
    "model.inertia" = {dist = "lognormal", sigma = 0.1}
    [pid]                           # ranges as in a search spec's [search]
    kp = [1.0, 3000.0]
    fixed = {kb = 0.0}
    [pid.static]
    derivative = ["error", "measurement"]
    [mpc]
    hp = [1.0, 64.0]
    [mpc.static]
    reference = ["linear", "preview"]
    [budget]
    n_screen = 512                  # Sobol candidates per family, split over its groups
    seed = 0
    refine_rounds = 0               # local rounds around the weighted picks (0: screen only)
    refine_per_pick = 32            # per round: this x weights x fronts candidates a family
    refine_factor = 0.15            # round r's box: this / 2**r of each range (its scale)
    [constraints]
    rho_margin = 0.005
    tension_floor = 0.1

Output (folder, default runs/compare/<spec name>): fronts.png, fronts.csv (the
non-dominated points of each family and front), weighted.csv (the point each
weight picks), candidates.csv (every candidate run, screened then refined), summary.json and the
verdict, printed.

Modules: `spec` (schema, `load_spec`, the per-family loop and variants), `search`
(screening and refinement), `fronts` (picks, non-dominated sets, CVaR, dominance),
`command` (`run`: the command and its output files).
"""

from jaxmpc.compare.fronts import (cvar, dominance, front_data, nondominated, statement,
                                   weighted_objectives)
from jaxmpc.compare.command import add_compare_arguments, main_compare, run
from jaxmpc.compare.search import Evaluator, Screen, per_group, refine_family, screen_family
from jaxmpc.compare.spec import (FAMILIES, FRONTS, SETTLE_TAIL, CompareSpec, base_cfg,
                                 load_spec, schema, variants)

__all__ = ["CompareSpec", "Evaluator", "FAMILIES", "FRONTS", "SETTLE_TAIL", "Screen", "add_compare_arguments",
           "base_cfg", "cvar", "dominance", "front_data", "load_spec", "main_compare",
           "nondominated", "per_group", "refine_family", "run", "schema", "screen_family",
           "statement", "variants", "weighted_objectives"]
