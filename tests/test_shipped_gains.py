"""Every shipped gains file is stable, tension-feasible and does not diverge.

For each `sweeps/paper/tuned_pid_*.toml` (found by glob, so a new file is
checked too), at the plant, task and PID modes its metadata names:
  * the closed loop's spectral radius at its operating point is < 1
    (`jaxmpc.stability`: the robot held at the start pose; the pendulum's
    velocity loop turning at the nominal 4 rad/s; the velocity tasks' marginal
    position modes dropped, `StabilityConfig.drop_for`);
  * the nonlinear run of its experiment (quantised encoders, the longer of the
    tuning window and the paper spec's duration) does not diverge, and on the
    robot every cable tension stays positive (no pushing cable).

The robot position file shipped before the retune has rho = 1.0086 (an
8.6 Hz mode growing 0.86 % per step, docs/issue8.md): that case fails until
the retuned gains land.
"""

from __future__ import annotations

import tomllib
from functools import partial
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from fastjit import compiled
from jaxmpc import tuning
from jaxmpc import rollout as ro
from jaxmpc import stability as st

PAPER = Path(__file__).resolve().parents[1] / "sweeps" / "paper"
GAINS_FILES = sorted(PAPER.glob("tuned_pid_*.toml"))
SPEC_FOR = {("pendulum", "velocity"): "fig2_pendulum.toml",
            ("cable_robot", "velocity"): "fig4_robot_velocity.toml",
            ("cable_robot", "position"): "fig5_robot_position.toml"}
# Stability margin: rho must be below 1 by more than the float64 eigenvalue
# rounding of a 36 x 36 Jacobian (~1e-12); no engineering margin is demanded.
RHO_LIMIT = 1.0 - 1e-9
MIN_TENSION = 0.0  # [N]: a cable must never push


def _setup(path):
    gains = tuning.load_gains(path)
    meta = gains.metadata
    plant, task = meta["plant"], meta["task"]
    spec = tomllib.loads((PAPER / SPEC_FOR[(plant, task)]).read_text())
    duration = max(float(meta.get("duration", 0.0)), float(spec["duration"]))
    cfg = ro.LoopConfig(plant=plant, task=task, controller="pid", duration=duration,
                        derivative=gains.derivative or "measurement",
                        anti_windup=gains.anti_windup or "clamp",
                        quantize=bool(spec.get("quantize", True)))
    g = gains.pid_gains(jnp.float64)
    return cfg, ro.default_scenario(cfg, gains=g, counts_per_rev=spec.get("counts_per_rev"))


def test_gains_files_found():
    names = {p.name for p in GAINS_FILES}
    assert {"tuned_pid_pendulum_velocity.toml", "tuned_pid_robot_velocity.toml",
            "tuned_pid_robot_position.toml"} <= names


@pytest.mark.parametrize("path", GAINS_FILES, ids=[p.stem for p in GAINS_FILES])
def test_shipped_gains_stable_feasible_not_diverged(path):
    cfg, sc = _setup(path)
    scfg = st.StabilityConfig()
    lin_cfg = cfg.replace(quantize=False)
    lin = compiled(partial(st.linearise, lin_cfg, scfg=scfg), sc)(sc)
    rho, lam = st.spectral_radius(np.asarray(lin.J), scfg.drop_for(lin_cfg))
    m = compiled(partial(ro.rollout, cfg), sc)(sc)
    problems = []
    if not float(rho) < RHO_LIMIT:
        f = abs(np.angle(lam)) / (2 * np.pi * cfg.Ts)
        problems.append(f"spectral radius {float(rho):.5f} >= 1 (mode at {float(f):.1f} Hz)")
    if bool(m.diverged):
        problems.append("the run diverged")
    if cfg.plant == "cable_robot" and not float(m.min_tension) > MIN_TENSION:
        problems.append(f"min tension {float(m.min_tension):.4f} N <= 0")
    assert not problems, f"{path.name}: " + "; ".join(problems)
