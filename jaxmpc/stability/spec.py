"""The analysis settings and the `[stability]` table of a stability spec.

A stability spec is a sweep spec (`jaxmpc.sweep`) with an optional table:

    [stability]  speed, phase, fixed_point, newton_iterations, drop, jacobian,
                 fast_compile (StabilityConfig); validate_mode, validate_duration,
                 validate_noise_std, validate_error_bound, validate_quantize,
                 validate_saturation_fraction, validate_kick (ValidationConfig)

Every field is typed and ranged through `jaxmpc.io.schema`, so a bad value fails
before anything compiles, as "<file>: stability.<field>: got ...; expected ...".
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from jaxmpc import rollout as ro
from jaxmpc import sweep
from jaxmpc.io.schema import Choice, Flag, ListOf, Number, SpecError, Table, validate
from jaxmpc.io.toml import read_toml
from jaxmpc.stability import points

FIXED_POINTS = ("nominal", "newton")
JACOBIANS = ("jacfwd", "map")


@dataclass(frozen=True)
class StabilityConfig:
    """Static settings of the linearisation.

    Attributes:
      speed: the operating speed [rad/s]: the pendulum turns at this constant
        speed (None: 4 rad/s); the robot is held still (None or 0; a robot
        speed is refused).
      phase: the pendulum's angle at the linearisation [rad] (0: hanging down).
      fixed_point: "nominal" (linearise at the nominal operating state, the
        default) or "newton" (first solve G(x) = x by Newton's method with the
        same Jacobian, then linearise there; a hold in a position task only).
      newton_iterations: Newton steps of the fixed-point solve.
      drop: eigenvalues closest to 1 left out of the spectral radius
        (None: n joints for a velocity task, 0 for position).
      jacobian: "jacfwd" (`jax.jacfwd`: the tangent basis vmapped) or "map"
        (the same jvp columns one at a time through `lax.map`; equal to
        rounding, less memory, slower under a vmap over variants).
      fast_compile: compile the map's and the check's functions on a CPU with
        `jaxmpc.core.compile.FAST_COMPILE` (XLA's backend optimisation off, no
        fusion emitters; the options of `jaxmpc reproduce --fast`). With jax
        0.10.2 the default options turn the robot MPC's Jacobian into an
        executable that runs for over 10 minutes for 2 variants (one loop
        fusion dominates); with these it runs in milliseconds. Results agree
        to rounding (a different summation order).
    """

    speed: float | None = None
    phase: float = 0.0
    fixed_point: str = "nominal"
    newton_iterations: int = 3
    drop: int | None = None
    jacobian: str = "jacfwd"
    fast_compile: bool = False

    def __post_init__(self):
        if self.fixed_point not in FIXED_POINTS:
            raise ValueError(
                f"fixed_point: got {self.fixed_point!r}; expected one of {FIXED_POINTS}")
        if self.jacobian not in JACOBIANS:
            raise ValueError(f"jacobian: got {self.jacobian!r}; expected one of {JACOBIANS}")
        if self.newton_iterations < 0:
            raise ValueError(f"newton_iterations: got {self.newton_iterations}; expected >= 0")
        if self.drop is not None and self.drop < 0:
            raise ValueError(f"drop: got {self.drop}; expected an integer >= 0 or None")

    def speed_for(self, cfg: ro.LoopConfig) -> float:
        """The operating speed [rad/s] for `cfg`'s plant."""
        plant = points.get(cfg.plant)
        if plant.moves:
            return plant.default_speed if self.speed is None else float(self.speed)
        if self.speed not in (None, 0, 0.0):
            raise ValueError(f"speed: got {self.speed!r}; the {cfg.plant} is linearised at a "
                             "held pose (0)")
        return 0.0

    def drop_for(self, cfg: ro.LoopConfig) -> int:
        """How many eigenvalues nearest 1 the spectral radius leaves out."""
        if self.drop is not None:
            return self.drop
        return cfg.n_joints if cfg.task == "velocity" else 0

    def method_for(self, cfg: ro.LoopConfig) -> str:
        """The fixed-point method for `cfg` (raises when "newton" does not apply)."""
        if self.fixed_point == "newton" and (cfg.task != "position" or self.speed_for(cfg) != 0):
            raise ValueError("fixed_point: 'newton' needs a hold (speed 0) in a position task; "
                             "a velocity task or a moving pendulum has no fixed point "
                             "(see the jaxmpc.stability docstring): use 'nominal'")
        return self.fixed_point


VALIDATION_MODES = ("hold", "trajectory")


@dataclass(frozen=True)
class ValidationConfig:
    """The nonlinear check of the predicted stability.

    Attributes:
      mode: "hold" (the operating point itself: the reference held at the
        start pose, or the pendulum's constant speed) or "trajectory" (the
        spec's own reference).
      duration: simulated time [s] (None: 2 s for a hold, the spec's
        duration for a trajectory).
      noise_std: sensor angle noise [rad] that excites the loop, so that an
        unstable loop departs even from an exact equilibrium.
      error_bound: the rollout's divergence bound [rad or rad/s] (None: the
        spec's, else LoopConfig's default).
      quantize: the encoder settings to run, a tuple of bools.
      saturation_fraction: a run whose current sits at the limit (on some
        joint) in at least this fraction of the steps of its second half is
        observed unstable, like a diverged one: saturation bounds an unstable
        loop into a limit cycle inside any useful error bound, while a stable
        loop only touches the limit on rare noise peaks.
      kick: a deterministic perturbation of a hold [m] (robot only; 0: none):
        the platform starts `kick` metres off the start pose (along a fixed
        oblique direction) and the reference steps back to the start pose in
        the first period, so the run is the loop's free response from a small
        perturbation; its per-step growth rate is reported (`growth`, compared
        with rho; the quantised runs report none: the encoder's counts swamp
        a small kick). Use it with noise_std = 0, and in float64 for a kick
        of ~1e-8 m (float32 rounds the joint angles at ~1e-5 rad).
    """

    mode: str = "hold"
    duration: float | None = None
    noise_std: float = 1e-6
    error_bound: float | None = None
    quantize: tuple = (False, True)
    saturation_fraction: float = 0.1
    kick: float = 0.0

    def __post_init__(self):
        if self.mode not in VALIDATION_MODES:
            raise ValueError(f"mode: got {self.mode!r}; expected one of {VALIDATION_MODES}")
        if self.kick < 0:
            raise ValueError(f"kick: got {self.kick!r}; expected >= 0 [m]")
        if self.kick and self.mode != "hold":
            raise ValueError("kick: perturbs a hold; use it with mode 'hold'")


SCHEMA = Table({
    "speed": Number(-1000.0, 1000.0, unit="rad/s", default=None),
    "phase": Number(-2 * math.pi, 2 * math.pi, unit="rad", default=None),
    "fixed_point": Choice(FIXED_POINTS, default=None),
    "newton_iterations": Number(0, 100, integer=True, default=None),
    "drop": Number(0, 10_000, integer=True, default=None),
    "jacobian": Choice(JACOBIANS, default=None),
    "fast_compile": Flag(default=None),
    "validate_mode": Choice(("none",) + VALIDATION_MODES, default=None),
    "validate_duration": Number(0.0, 1e4, lo_open=True, unit="s", default=None),
    "validate_noise_std": Number(0.0, 1.0, unit="rad", default=None),
    "validate_error_bound": Number(0.0, None, lo_open=True, default=None),
    "validate_quantize": ListOf(Flag(), max_len=2, unique=True, default=None),
    "validate_saturation_fraction": Number(0.0, 1.0, lo_open=True, default=None),
    "validate_kick": Number(0.0, 0.01, unit="m", default=None),
}, default={})
"""The `[stability]` table (absent fields: the dataclasses' defaults)."""


def load_stability_spec(path: str | Path) -> tuple[sweep.SweepSpec, dict]:
    """A sweep spec plus the fields its `[stability]` table sets (validated, the
    absent ones left out; the table is removed before the sweep validation).

    Raises:
      SpecError (a ValueError): "<file>: <field>: got ...; expected ...".
    """
    path = Path(path)
    tree, text = read_toml(path)
    table = tree.pop("stability", {})
    spec = sweep.parse_spec(tree, text, base_dir=path.parent, source=path.name)
    values = validate({"stability": table}, Table({"stability": SCHEMA}), path.name)["stability"]
    given = {k: v for k, v in values.items() if v is not None}
    if not points.get(spec.plant).moves and given.get("speed", 0.0) != 0.0:
        raise SpecError(path.name, "stability.speed", repr(given["speed"]),
                        f"0 (the {spec.plant} is linearised at a held pose)")
    return spec, given


def settings(given: dict, **overrides) -> tuple[StabilityConfig, str, dict]:
    """(StabilityConfig, validation mode, ValidationConfig fields) from the fields
    of a `[stability]` table, with command-line `overrides` (None: not given):
    speed, fixed_point, fast_compile, validate (the mode), duration, noise_std,
    error_bound, kick."""
    skw = {k: v for k, v in given.items() if not k.startswith("validate_")}
    vkw = {k[len("validate_"):]: v for k, v in given.items() if k.startswith("validate_")}
    for key in ("speed", "fixed_point", "fast_compile"):
        if overrides.get(key) is not None:
            skw[key] = overrides[key]
    for key in ("duration", "noise_std", "error_bound", "kick"):
        if overrides.get(key) is not None:
            vkw[key] = overrides[key]
    mode = vkw.pop("mode", "none")
    if overrides.get("validate") is not None:
        mode = overrides["validate"]
    if "quantize" in vkw:
        vkw["quantize"] = tuple(vkw["quantize"])
    return StabilityConfig(**skw), mode, vkw


__all__ = [
    "FIXED_POINTS",
    "JACOBIANS",
    "SCHEMA",
    "VALIDATION_MODES",
    "StabilityConfig",
    "ValidationConfig",
    "load_stability_spec",
    "settings",
]
