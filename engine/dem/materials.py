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


# Sub-model slots and their named variants. The first name of each slot is the default; the ids
# are the positions in these tuples and are what the kernels receive.
MODEL_CHOICES: dict[str, tuple[str, ...]] = {
    # hertz: keeps the small tensile tail at the end of a contact, so the realised restitution
    #   equals the input exactly (EDEM's Hertz-Mindlin as documented).
    # hertz_clipped: F_n clipped at zero (raises realised e, e.g. 0.5 -> ~0.55).
    "normal": ("hertz", "hertz_clipped"),
    # mindlin: no-slip tangential spring with history and damping; off: frictionless.
    "tangential": ("mindlin", "off"),
    # total: Coulomb cap applied to spring + damping force (EDEM / physics.md);
    # spring: cap applied to the spring force only, damping only while sticking (LIGGGHTS).
    "coulomb": ("total", "spring"),
    # type_a: EDEM standard, constant directional torque on each body's own angular velocity;
    # relative: the same torque on the relative angular velocity (LIGGGHTS cdt);
    # epsd: elastic-plastic spring-dashpot (EDEM type C, Ai et al. 2011); off.
    "rolling": ("type_a", "relative", "epsd", "off"),
    # lever arm of the rolling torque: com = contact point to the clump's centre of mass (EDEM),
    # element = the element sphere's radius, reduced = R* (LIGGGHTS cdt).
    "rolling_lever": ("com", "element", "reduced"),
    # off: no cohesion; sjkr: simplified JKR, F = k * contact area (k = cohesion_energy_density).
    "cohesion": ("off", "sjkr"),
    # type A at rest: step = limited so one step cannot reverse the rotation (no chatter);
    # none = the raw constant torque, chatter included (EDEM's behaviour, for comparison).
    "rolling_limit": ("step", "none"),
}

MODEL_OPTIONS_DEFAULTS: dict[str, float] = {
    "epsd_damping_ratio": 0.3,  # eta_r of the type C viscous part
}


@dataclass(frozen=True)
class ModelSpec:
    normal: str = "hertz"
    tangential: str = "mindlin"
    coulomb: str = "total"
    rolling: str = "type_a"
    rolling_lever: str = "com"
    cohesion: str = "off"
    rolling_limit: str = "step"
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
