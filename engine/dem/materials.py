"""Materials, per-pair contact properties and the contact-model specification.

Material inputs become (ntypes x ntypes) tables of E*, G*, beta(e), mu_s, mu_r once, here in
Python, with range checks; the kernels only index them (a design factor changes a table entry,
never a kernel). Model choices are resolved from names to integer ids before anything runs and
the resolved spec is stored with every result.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field

import numpy as np

from engine.params import ParameterError


@dataclass(frozen=True)
class Material:
    """Bulk elastic properties of one material (SI)."""

    name: str
    density: float  # kg/m3
    poisson_ratio: float
    shear_modulus: float  # Pa

    @property
    def youngs_modulus(self) -> float:
        return 2.0 * self.shear_modulus * (1.0 + self.poisson_ratio)

    def validate(self) -> None:
        where = f"materials.{self.name}"
        if not (0.0 <= self.poisson_ratio <= 0.5):
            raise ParameterError(f"{where}.poisson_ratio", "allowed range [0, 0.5]")
        if not (self.shear_modulus > 0 and math.isfinite(self.shear_modulus)):
            raise ParameterError(f"{where}.shear_modulus", "must be a positive number (Pa)")
        if not (self.density > 0 and math.isfinite(self.density)):
            raise ParameterError(f"{where}.density", "must be a positive number (kg/m3)")


# allowed (low, high) of each pair coefficient, inclusive; the one source of these ranges
PAIR_RANGES: dict[str, tuple[float, float]] = {
    "restitution": (0.01, 1.0),
    "static_friction": (0.0, 2.0),
    "rolling_friction": (0.0, 1.0),
    "cohesion_energy_density": (0.0, 1e8),  # J/m3
}


@dataclass(frozen=True)
class PairProperties:
    """Contact coefficients of one material pair."""

    restitution: float
    static_friction: float
    rolling_friction: float
    cohesion_energy_density: float = 0.0  # J/m3, used by the "sjkr" cohesion model only

    def validate(self, where: str) -> None:
        for name, (lo, hi) in PAIR_RANGES.items():
            value = getattr(self, name)
            if not (lo <= value <= hi):
                raise ParameterError(f"{where}.{name}",
                                     f"value {value!r} outside the allowed range [{lo:g}, {hi:g}]")


# The one table of contact sub-models: slot -> its variants as (name, what it does), the default
# first. A variant's id is its position in its slot; MODEL_CHOICES, the kernels' id constants
# below and the docs are all derived from this table. Add a variant at the END of its slot and
# never reorder: the ids are compiled into the disk-cached kernels (engine/dem/contact.py), which
# numba does not recompile when only this file changes.
MODEL_TABLE: dict[str, tuple[tuple[str, str], ...]] = {
    "normal": (
        ("hertz", "Hertz spring + viscous damping; keeps the small tensile tail at the end of a "
                  "contact, so the realised restitution equals the input exactly (EDEM)"),
        ("hertz_clipped", "as hertz with F_n clipped at zero (raises the realised e, "
                          "e.g. 0.5 -> ~0.55)"),
    ),
    "tangential": (
        ("mindlin", "no-slip Mindlin spring on the accumulated displacement, with damping"),
        ("off", "frictionless: no tangential force, no history"),
    ),
    "coulomb": (
        ("total", "Coulomb cap mu_s |F_n| on spring + damping force (EDEM)"),
        ("spring", "cap on the spring force only, damping only while sticking (LIGGGHTS)"),
    ),
    "rolling": (
        ("type_a", "EDEM standard: constant torque mu_r |F_n| L against each body's own "
                   "angular velocity"),
        ("relative", "the same constant torque with lever R* on the relative angular velocity "
                     "(LIGGGHTS rolling_friction cdt)"),
        ("epsd", "elastic-plastic spring-dashpot on the relative rolling rotation "
                 "(EDEM type C, Ai et al. 2011)"),
        ("off", "no rolling resistance"),
    ),
    "rolling_lever": (
        ("com", "type_a lever = distance from the contact point to the clump's centre of mass "
                "(EDEM)"),
        ("element", "type_a lever = the element sphere's radius"),
        ("reduced", "type_a lever = R* (LIGGGHTS cdt)"),
    ),
    "cohesion": (
        ("off", "no cohesion"),
        ("sjkr", "simplified JKR: attraction k pi R* d = k x Hertz contact area "
                 "(k = cohesion_energy_density, J/m3); the Coulomb and rolling caps see the "
                 "Hertz force before the attraction, so cohesion raises them (LIGGGHTS' "
                 "default, tangential_reduce off)"),
        ("sjkr_net", "as sjkr, but the caps see the net normal force (attraction "
                     "subtracted; LIGGGHTS' tangential_reduce on)"),
    ),
    "rolling_limit": (
        ("step", "type_a limited so that one step cannot reverse the rotation (no chatter)"),
        ("none", "the raw constant torque, chatter at rest included (EDEM's behaviour)"),
        ("implicit", "the constant torque stepped implicitly, as a set-valued law at rest: a "
                     "body the moment can hold this step stops, otherwise M against its spin"),
    ),
}

# slot -> variant names in id order (what ModelSpec validates against)
MODEL_CHOICES: dict[str, tuple[str, ...]] = {
    slot: tuple(name for name, _ in variants) for slot, variants in MODEL_TABLE.items()
}

# The default of each slot: its first variant, except where a later finding changed it without
# renumbering the ids. rolling_limit: EDEM documents type A as the constant torque, which at rest
# holds a body against any torque up to mu_r |F_n| L. Stepped explicitly (`none`, `step`) it
# does not: a sphere on a slope it should hold creeps down at a rate proportional to the time
# step, and the stacking test's heap never comes to rest (it slumps by 10+ deg over 20 s).
# Stepped implicitly it holds, and the heap is at rest 0.5 s after the lift (docs/engine.md,
# docs/stacking.md).
MODEL_DEFAULTS: dict[str, str] = {
    **{slot: variants[0][0] for slot, variants in MODEL_TABLE.items()},
    "rolling_limit": "implicit",
}


def model_id(slot: str, name: str) -> int:
    """The integer id the kernels receive for variant ``name`` of ``slot``."""
    return MODEL_CHOICES[slot].index(name)


# Id constants the kernels compare against (numba freezes module-level ints into the machine
# code, which is right for these: they are fixed by the table above). Name = SLOT_VARIANT;
# tests/test_engine_variants.py checks that every variant has one and every one matches.
NORMAL_HERTZ = model_id("normal", "hertz")
NORMAL_HERTZ_CLIPPED = model_id("normal", "hertz_clipped")
TANGENTIAL_MINDLIN = model_id("tangential", "mindlin")
TANGENTIAL_OFF = model_id("tangential", "off")
COULOMB_TOTAL = model_id("coulomb", "total")
COULOMB_SPRING = model_id("coulomb", "spring")
ROLLING_TYPE_A = model_id("rolling", "type_a")
ROLLING_RELATIVE = model_id("rolling", "relative")
ROLLING_EPSD = model_id("rolling", "epsd")
ROLLING_OFF = model_id("rolling", "off")
ROLLING_LEVER_COM = model_id("rolling_lever", "com")
ROLLING_LEVER_ELEMENT = model_id("rolling_lever", "element")
ROLLING_LEVER_REDUCED = model_id("rolling_lever", "reduced")
COHESION_OFF = model_id("cohesion", "off")
COHESION_SJKR = model_id("cohesion", "sjkr")
COHESION_SJKR_NET = model_id("cohesion", "sjkr_net")
ROLLING_LIMIT_STEP = model_id("rolling_limit", "step")
ROLLING_LIMIT_NONE = model_id("rolling_limit", "none")
ROLLING_LIMIT_IMPLICIT = model_id("rolling_limit", "implicit")

MODEL_OPTIONS_DEFAULTS: dict[str, float] = {
    "epsd_damping_ratio": 0.3,  # eta_r of the type C viscous part
}


@dataclass(frozen=True)
class ModelSpec:
    normal: str = MODEL_DEFAULTS["normal"]
    tangential: str = MODEL_DEFAULTS["tangential"]
    coulomb: str = MODEL_DEFAULTS["coulomb"]
    rolling: str = MODEL_DEFAULTS["rolling"]
    rolling_lever: str = MODEL_DEFAULTS["rolling_lever"]
    cohesion: str = MODEL_DEFAULTS["cohesion"]
    rolling_limit: str = MODEL_DEFAULTS["rolling_limit"]
    options: dict[str, float] = field(default_factory=lambda: dict(MODEL_OPTIONS_DEFAULTS))

    @classmethod
    def from_mapping(cls, spec: Mapping[str, object] | None) -> ModelSpec:
        spec = dict(spec or {})
        options = dict(MODEL_OPTIONS_DEFAULTS)
        given: Mapping[str, object] = spec.pop("options", None) or {}  # type: ignore[assignment]
        options.update({k: float(v) for k, v in given.items()})  # type: ignore[arg-type]
        for key in options:
            if key not in MODEL_OPTIONS_DEFAULTS:
                raise ParameterError(
                    f"model.options.{key}",
                    "unknown option; known: " + ", ".join(MODEL_OPTIONS_DEFAULTS),
                )
        kwargs: dict[str, str] = {}
        for slot, value in spec.items():
            if slot not in MODEL_CHOICES:
                raise ParameterError(
                    f"model.{slot}", "unknown model slot; known: " + ", ".join(MODEL_CHOICES)
                )
            if value not in MODEL_CHOICES[slot]:
                raise ParameterError(
                    f"model.{slot}", f"unknown variant {value!r}; allowed: "
                    + ", ".join(MODEL_CHOICES[slot])
                )
            kwargs[slot] = str(value)
        eta = options["epsd_damping_ratio"]
        if not (0.0 <= eta <= 1.0):
            raise ParameterError("model.options.epsd_damping_ratio", "allowed range [0, 1]")
        return cls(**kwargs, options=options)

    def ids(self) -> np.ndarray:
        """Integer ids in the kernel's slot order (normal, tangential, coulomb, rolling, lever,
        cohesion, rolling limit)."""
        return np.array(
            [MODEL_CHOICES[s].index(getattr(self, s)) for s in MODEL_CHOICES], dtype=np.int64
        )

    def to_dict(self) -> dict:
        return asdict(self)


def damping_beta(restitution: float) -> float:
    """beta = ln(e) / sqrt(ln(e)^2 + pi^2) (EDEM Hertz-Mindlin); 0 for e = 1."""
    if restitution >= 1.0:
        return 0.0
    le = math.log(restitution)
    return le / math.sqrt(le * le + math.pi * math.pi)


@dataclass
class PairTables:
    """(ntypes, ntypes) float arrays the kernels index by material type."""

    e_star: np.ndarray  # effective Young's modulus E*, Pa
    g_star: np.ndarray  # effective shear modulus G*, Pa
    beta: np.ndarray  # damping ratio term from restitution
    mu_s: np.ndarray
    mu_r: np.ndarray
    k_coh: np.ndarray  # cohesion energy density, J/m3


def build_pair_tables(
    materials: list[Material], pairs: Mapping[tuple[str, str], PairProperties]
) -> PairTables:
    """Turn materials and pair coefficients into symmetric tables (index = position in list).

    Every pair of materials that can meet needs an entry; a missing one is an error naming it.
    """
    n = len(materials)
    names = [m.name for m in materials]
    for m in materials:
        m.validate()
    tab = {k: np.zeros((n, n)) for k in ("e_star", "g_star", "beta", "mu_s", "mu_r", "k_coh")}
    for a in range(n):
        for b in range(n):
            ma, mb = materials[a], materials[b]
            key = (names[a], names[b])
            props = pairs.get(key) or pairs.get((names[b], names[a]))
            if a != b and key in pairs and (names[b], names[a]) in pairs and \
                    pairs[key] != pairs[(names[b], names[a])]:
                # the table must be symmetric: one pair, one set of coefficients
                raise ParameterError(f"pairs.{names[b]}-{names[a]}",
                                     f"given in both orders with different values; give "
                                     f"{names[a]}-{names[b]} once")
            if props is None:
                raise ParameterError(f"pairs.{names[a]}-{names[b]}", "missing pair properties")
            props.validate(f"{names[a]}-{names[b]}")
            # 1/E* = (1-nu_i^2)/E_i + (1-nu_j^2)/E_j ; 1/G* = (2-nu_i)/G_i + (2-nu_j)/G_j
            tab["e_star"][a, b] = 1.0 / (
                (1 - ma.poisson_ratio**2) / ma.youngs_modulus
                + (1 - mb.poisson_ratio**2) / mb.youngs_modulus
            )
            tab["g_star"][a, b] = 1.0 / (
                (2 - ma.poisson_ratio) / ma.shear_modulus
                + (2 - mb.poisson_ratio) / mb.shear_modulus
            )
            tab["beta"][a, b] = damping_beta(props.restitution)
            tab["mu_s"][a, b] = props.static_friction
            tab["mu_r"][a, b] = props.rolling_friction
            tab["k_coh"][a, b] = props.cohesion_energy_density
    return PairTables(**tab)
