"""The verdicts of `jaxmpc.reproduce.findings` follow from the numbers.

`findings` states its rules in its docstring (fixed before the run):
  (1) gravity error holds when the PID's fitted sinusoid amplitude is >= 2x
      the MPC's and >= 2 velocity quanta (2 pi / counts / T_s);
  (2) smoothness holds in an experiment when the MPC's RMS du is below the
      PID's; "partly" names the experiments where it does;
  (3) overshoot (robot position) holds when the PID overshoots by more than
      2 encoder counts and the MPC does not; "partly" when both do and the
      PID's is >= 3x the MPC's; n/a when the run ends before the move.
Here each rule is fed synthetic results built so that the numbers sit on
either side of each threshold, and the verdict must flip accordingly. No
rollout is run.
"""

from __future__ import annotations

from types import SimpleNamespace as NS

import numpy as np
import pytest

from jaxmpc import reproduce

TS = 2e-3
PEND_COUNTS = 65536
ROBOT_COUNTS = 8192
QUANTUM = 2 * np.pi / PEND_COUNTS / TS  # [rad/s] velocity quantum
COUNT = 2 * np.pi / ROBOT_COUNTS  # [rad] one encoder count


def _pend_traces(amplitude, seed):
    """Speed steps 2, 4 rad/s of 1 s; error amplitude * sin(theta) + tiny noise."""
    t = np.arange(1000) * TS
    ref = np.where(t < 1.0, 2.0, 4.0)
    theta = np.cumsum(ref) * TS
    noise = 1e-6 * np.random.default_rng(seed).normal(size=t.shape)
    err = amplitude * np.sin(theta) + noise
    return NS(t=t, y=(ref + err)[:, None], ref=ref[:, None], q_meas=theta[:, None])


def _pendulum(a_mpc, a_pid, du_mpc=1.0, du_pid=2.0):
    spec = NS(plant="pendulum", task="velocity", name="fig2", counts_per_rev=PEND_COUNTS,
              Ts=TS, steady_after=0.5)
    ref = NS(velocity_steps=np.array([2.0, 4.0]), step_duration=1.0)
    return dict(spec=spec, reference=ref, duration=2.0,
                mpc=NS(traces=_pend_traces(a_mpc, 0), rms_du=np.array([du_mpc])),
                pid=NS(traces=_pend_traces(a_pid, 1), rms_du=np.array([du_pid])))


def _robot_position(o_mpc, o_pid, du_mpc=1.0, du_pid=2.0, duration=1.5):
    spec = NS(plant="cable_robot", task="position", name="fig5", counts_per_rev=ROBOT_COUNTS,
              Ts=TS)
    t = np.arange(int(round(duration / TS))) * TS
    ref = np.clip(t, 0.0, 1.0)[:, None] * np.ones(6)

    def run(o):
        y = ref.copy()
        y[t > 1.0, 0] += o * np.exp(-(t[t > 1.0] - 1.0) / 0.05)
        return NS(traces=NS(t=t, y=y, ref=ref), overshoot=np.full(6, o), rms_du=np.full(6, du_pid),
                  settling_time=0.1)

    m, p = run(o_mpc), run(o_pid)
    m.rms_du = np.full(6, du_mpc)
    return dict(spec=spec, reference=NS(duration=1.0), move_end=1.0, duration=duration,
                settle_band=0.002, mpc=m, pid=p)


def _verdict(results, number):
    out = {f["finding"][:3]: f["verdict"] for f in reproduce.findings(results)}
    return out[f"({number})"]


@pytest.mark.parametrize("a_mpc,a_pid,expected", [
    (0.5 * QUANTUM, 4 * QUANTUM, "holds"),
    (2 * QUANTUM, 4 * QUANTUM, "holds"),  # exactly 2x and 4 quanta: the rule's >=
    (0.1 * QUANTUM, 1.5 * QUANTUM, "does not hold (MPC"),  # 15x smaller, below 2 quanta
    (3 * QUANTUM, 4 * QUANTUM, "does not hold (the MPC's sinusoid is not 2x"),
])
def test_gravity_finding_follows_its_rule(a_mpc, a_pid, expected):
    verdict = _verdict([_pendulum(a_mpc, a_pid)], 1)
    assert verdict.startswith(expected), verdict
    f = reproduce.findings([_pendulum(a_mpc, a_pid)])[0]["numbers"]
    # the fit recovers the amplitudes it judged (noise 1e-6 rad/s)
    assert f["amplitude_pid"] == pytest.approx(a_pid, abs=1e-5)
    assert f["amplitude_mpc"] == pytest.approx(a_mpc, abs=1e-5)


def test_smoothness_finding_follows_its_rule():
    smooth = _pendulum(0.0, 0.0, du_mpc=1.0, du_pid=2.0)
    rough = _robot_position(0.0, 0.0, du_mpc=3.0, du_pid=2.0)
    assert _verdict([smooth, _robot_position(0, 0, du_mpc=1.0, du_pid=2.0)], 2) == "holds"
    assert _verdict([_pendulum(0, 0, du_mpc=2.0, du_pid=1.0), rough], 2) == "does not hold"
    assert _verdict([smooth, rough], 2) == "partly (holds in fig2 only)"
    # equal is not smoother
    assert _verdict([_pendulum(0, 0, du_mpc=2.0, du_pid=2.0)], 2) == "does not hold"


@pytest.mark.parametrize("o_mpc,o_pid,kw,expected", [
    (1.5 * COUNT, 5 * COUNT, {}, "holds"),  # PID > 2 counts, MPC <= 2 counts
    (2.0 * COUNT, 2.5 * COUNT, {}, "holds"),  # MPC exactly at 2 counts: does not overshoot
    (3 * COUNT, 9 * COUNT, {}, "partly"),  # both overshoot, PID exactly 3x
    (3 * COUNT, 8.9 * COUNT, {}, "does not hold (both overshoot, the PID less than 3x"),
    (6 * COUNT, 4 * COUNT, {}, "does not hold (both overshoot, the MPC more"),
    (0.0, 1.9 * COUNT, {}, "does not hold (the PID does not overshoot"),
    (0.0, 5 * COUNT, dict(duration=1.0), "n/a"),  # run ends with the move
])
def test_overshoot_finding_follows_its_rule(o_mpc, o_pid, kw, expected):
    verdict = _verdict([_robot_position(o_mpc, o_pid, **kw)], 3)
    assert verdict.startswith(expected), verdict
