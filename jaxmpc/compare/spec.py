"""The compare spec: its schema, `load_spec` (validated before anything compiles), and
the loop configuration and variant batch it fixes for each family."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import jax
import jax.numpy as jnp

from jaxmpc import rollout as ro
from jaxmpc import variants as V
from jaxmpc.core.pytree import cast
from jaxmpc.io import fields as F
from jaxmpc.io.schema import Choice, Flag, ListOf, Number, SpecError, Table
from jaxmpc.io.toml import parse_toml
from jaxmpc.sweep.spec import plant_of
from jaxmpc.tuning import constraints as cons
from jaxmpc.tuning import search as S
from jaxmpc.tuning.evaluate import variants_from_spec
from jaxmpc.tuning.settings import DTYPES

FAMILIES = ("pid", "mpc")
FRONTS = ("nominal", "cvar")
SECTIONS = ("compare", "reference", "nominal", "distribution", "pid", "mpc", "budget",
            "constraints")
SETTLE_TAIL = 0.2  # s: the error must stay in the band over the window's last SETTLE_TAIL


def schema(plant: str) -> Table:
    """The schema of a compare spec for `plant` (the [pid]/[mpc] ranges are checked
    by the search spec's parser, `_family`)."""
    any_table = Table(keys=lambda k: None, values=_Any(), default=None)
    return Table({
        "compare": Table({
            "plant": F.PLANT,
            "task": Choice(("position", "velocity")),
            "duration": Number(0.0, 600.0, lo_open=True, unit="s"),
            "quantize": Flag(default=True),
            "dtype": Choice(DTYPES, default="float32"),
            "du_weights": ListOf(Number(0.0, None), unique=True),
            "alpha": Number(0.0, 1.0, lo_open=True, default=0.25),
            "families": ListOf(Choice(FAMILIES), unique=True, default=list(FAMILIES)),
        }),
        "reference": Table({
            "velocity_steps": ListOf(Number(-1e3, 1e3), min_len=2),
            "step_duration": Number(0.0, 600.0, lo_open=True, unit="s"),
        }, default=None),
        "nominal": Table(V.schema(plant), default={}),
        "distribution": Table(V.schema(plant), default=None),
        "pid": any_table,
        "mpc": any_table,
        "budget": Table({
            "n_screen": Number(2, 1 << 20, integer=True, default=256),
            "seed": Number(0, 2**31 - 1, integer=True, default=0),
            "refine_rounds": Number(0, 20, integer=True, default=0),
            "refine_per_pick": Number(1, 1 << 16, integer=True, default=32),
            "refine_factor": Number(0.0, 1.0, lo_open=True, default=0.15),
        }, default={}),
        "constraints": Table({
            "rho_margin": Number(0.0, 1.0, default=cons.DEFAULT_RHO_MARGIN),
            "tension_floor": Number(None, None, default=cons.DEFAULT_TENSION_FLOOR),
            "allow_divergence": Flag(default=False),
        }, default={}),
    })


class _Any:
    default = None

    def check(self, value, path, source):
        return value


@dataclass(frozen=True)
class CompareSpec:
    """A validated compare spec (`load_spec`)."""

    path: Path
    compare: dict
    du_weights: tuple
    nominal: V.VariantSpec
    distribution: V.VariantSpec | None
    reference: dict  # pendulum only: velocity_steps, step_duration (empty: the default)
    families: dict  # family -> dict(space, static, groups, fixed)
    n_screen: int
    seed: int
    constraints: cons.Constraints
    digest: str
    refine: dict  # rounds, per_pick, factor (`refine_family`)

    @property
    def name(self) -> str:
        return self.path.stem


def _fail(source, where, got, expected):
    raise SpecError(source, where, repr(got), expected)


def _family(source, name, table, controller) -> dict:
    from jaxmpc.tuning.search_run import parse_family

    family = parse_family(source, name, table, controller)
    static = family["static"]
    return dict(family, groups=S.expand_groups(static) if static else ())


def load_spec(path) -> CompareSpec:
    """Parses and validates a compare spec completely (raises SpecError, a
    ValueError, naming `file: section.key`) before anything compiles."""
    path = Path(path)
    source = path.name
    text = path.read_text()
    tree = parse_toml(text, source)
    plant = plant_of(tree, source, "compare")
    v = schema(plant).check(tree, "", source)
    comp = v["compare"]
    if v["reference"] is not None and plant != "pendulum":
        _fail(source, "reference", tree["reference"], "no [reference] for the robot (its move "
              "is the paper's)")
    nominal = V.parse(v["nominal"], plant, source, "nominal")
    dist = (V.parse(v["distribution"], plant, source, "distribution")
            if v["distribution"] is not None else None)
    for where, vs in (("nominal", nominal), ("distribution", dist)):
        if vs is not None and vs.static_axes:
            _fail(source, f"{where}.grid", vs.static_axes, "no static axes here (the static "
                  "choices are the families' [pid.static] / [mpc.static])")
    fams = {}
    for fam in comp["families"]:
        if v[fam] is None:
            _fail(source, fam, None, f"a table [{fam}] (its search ranges)")
        fams[fam] = _family(source, fam, v[fam], fam)
    b = v["budget"]
    constraints = cons.Constraints(**v["constraints"])
    spec = CompareSpec(path, comp, tuple(float(x) for x in sorted(comp["du_weights"])),
                       nominal, dist, v["reference"] or {}, fams, int(b["n_screen"]),
                       int(b["seed"]), constraints,
                       hashlib.sha256(text.encode()).hexdigest()[:16],
                       dict(rounds=int(b["refine_rounds"]), per_pick=int(b["refine_per_pick"]),
                            factor=float(b["refine_factor"])))
    for fam in spec.families:  # every static group must make a valid LoopConfig
        for g in spec.families[fam]["groups"]:
            try:
                base_cfg(spec, fam).replace(**g)
            except ValueError as e:
                raise SpecError(source, f"{fam}.static", repr(g), str(e)) from None
    return spec


def base_cfg(spec: CompareSpec, family: str) -> ro.LoopConfig:
    c = spec.compare
    sets = [spec.nominal] + ([] if spec.distribution is None else [spec.distribution])
    return ro.LoopConfig(plant=c["plant"], task=c["task"], controller=family,
                         duration=float(c["duration"]), quantize=c["quantize"],
                         sensor_noise=any(vs.has_noise for vs in sets))


def variants(spec: CompareSpec, family: str):
    """(batch, n_nominal, rows): the nominal variants then the distribution's, one batch
    (the same for both families: same payloads, model errors and noise keys)."""
    if spec.compare["dtype"] == "float64" and not jax.config.jax_enable_x64:
        jax.config.update("jax_enable_x64", True)
    dtype = jnp.dtype(spec.compare["dtype"])
    cfg = base_cfg(spec, family)

    def base_of(vs):
        base = ro.default_scenario(cfg, seed=vs.seed)
        if spec.reference:
            e = base.reference
            base = base._replace(reference=e.__class__(
                horizon_velocity=e.horizon_velocity,
                velocity_steps=jnp.asarray(spec.reference["velocity_steps"],
                                           e.velocity_steps.dtype),
                step_duration=jnp.asarray(spec.reference["step_duration"],
                                          e.step_duration.dtype)))
        return cast(base, dtype)

    nb, nrows = variants_from_spec(cfg, spec.nominal, base_of(spec.nominal))
    if spec.distribution is None:
        return nb, len(nrows), nrows
    db, drows = variants_from_spec(cfg, spec.distribution, base_of(spec.distribution))
    batch = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b]), nb, db)
    return batch, len(nrows), nrows + drows
