"""Unmodelled effects as real model extensions (docs/gap.md).

Each effect is off in the baseline and has a magnitude; ``effect.apply(model, magnitude)``
returns a new ``BenchModel`` (the model description record of ``engine.scenes.bench``) with
the effect built in: a different clump template, a size/shape spread, a contact sub-model
variant, a pair property, or a protocol setting. Nothing here is a correction factor on an
observable: every effect acts through the simulation.

    from engine.gap.effects import EFFECTS, register_effect, Effect
    flat = EFFECTS["flattened"].apply(model, 1.0)   # the 15.1 x 12.8 mm cross-section

Users add their own with ``register_effect(Effect(name, ..., apply_fn=...))``.

Kernel rattling puts a kernel body inside each dropped and rolled nut, held in a spherical
cavity and touching it from inside (engine/dem/cavity.py); the glued slide groups, the nut
plates, the bulk-density fill and the stacking scene take none.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from engine.dem.templates import NUT_SPHERES_MM
from engine.gap.observables import BENCH_OBSERVABLES as _BENCH
from engine.gap.observables import OBSERVABLES
from engine.scenes.bench import BenchModel

__all__ = [
    "Effect",
    "EFFECTS",
    "register_effect",
    "flattened_spheres",
    "smoother_spheres",
    "BENCH_OBSERVABLES",
]

# observables of the bench tests (engine.scenes.bench) and of the stacking test
BENCH_OBSERVABLES = frozenset(_BENCH)
ALL_OBSERVABLES = frozenset(OBSERVABLES)

# the real nut (study section 1), mm
NUT_LENGTH_MM, NUT_WIDTH_MM, NUT_THICKNESS_MM = 24.9, 15.1, 12.8
# relative sds of the nut-to-nut spread (study section 1): width 0.38 / 15.1, thickness
# 0.45 / 12.8 (the cross-section spread is taken as the thickness one)
SIZE_SD, SHAPE_SD = 0.38 / 15.1, 0.45 / 12.8


@dataclass(frozen=True)
class Effect:
    """One unmodelled effect.

    magnitude : 0 = off (the baseline); ``reference`` is the magnitude its signature is
        taken at and ``bounds`` the range a diagnosis may fit; ``categorical`` effects are
        switches (magnitude 0 or 1, fitted values read as "how much of the switch")
    reaches : the observables it can change (others are exactly unchanged: the scene does
        not read what the effect sets), so a diagnosis need not simulate them
    """

    name: str
    description: str
    unit: str
    reference: float
    bounds: tuple[float, float]
    apply_fn: Callable[[BenchModel, float], BenchModel]
    reaches: frozenset[str] = ALL_OBSERVABLES
    categorical: bool = False
    meta: Mapping[str, object] = field(default_factory=dict)
    # magnitude a diagnosis takes the signature at (default: the reference); smaller for an
    # effect whose response saturates (a flattened nut laid flat ends by sliding, not rolling)
    probe: float | None = None

    @property
    def probe_magnitude(self) -> float:
        return self.reference if self.probe is None else self.probe

    def apply(self, model: BenchModel, magnitude: float | None = None) -> BenchModel:
        a = self.reference if magnitude is None else float(magnitude)
        if self.categorical:
            a = 1.0 if a >= 0.5 else 0.0
        lo, hi = self.bounds
        a = min(max(a, lo), hi)
        if a == 0.0:
            return model
        return self.apply_fn(model, a)

    def to_dict(self) -> dict:
        return {"name": self.name, "description": self.description, "unit": self.unit,
                "reference": self.reference, "bounds": list(self.bounds),
                "reaches": sorted(self.reaches), "categorical": self.categorical}


EFFECTS: dict[str, Effect] = {}


def register_effect(effect: Effect, replace: bool = False) -> Effect:
    """Add an effect to the library (``replace`` to overwrite a name)."""
    if effect.name in EFFECTS and not replace:
        raise ValueError(f"effect {effect.name!r} already registered")
    EFFECTS[effect.name] = effect
    return effect


# ------------------------------------------------------------------------------ shapes


def flattened_spheres(fraction: float, base=NUT_SPHERES_MM) -> tuple:
    """The study's clump flattened toward the real 15.1 x 12.8 mm cross-section.

    Each element sphere (x, 0, 0, r) of the axisymmetric clump becomes two spheres at
    y = +-d with radius r', so that the cross-section is W(f) wide (y) and T(f) thick (z):
    r' = r T / 15, d = r (W / 15) - r'. The length is kept: the x positions are stretched so
    that the end spheres still reach the clump's ends. ``fraction`` 0 gives the study's
    clump (15 x 15), 1 the measured 15.1 x 12.8 mm; a non-axisymmetric, 14-sphere clump.
    """
    f = float(fraction)
    base_d = 2 * max(r for *_, r in base)  # 15 mm
    width = base_d + f * (NUT_WIDTH_MM - base_d)
    thick = base_d + f * (NUT_THICKNESS_MM - base_d)
    half_len = max(abs(x) + r for x, _, _, r in base)
    x_end, r_end = max((abs(x), r) for x, _, _, r in base)
    stretch = (half_len - r_end * thick / base_d) / x_end if x_end > 0 else 1.0
    out = []
    for x, _, _, r in base:
        rr = r * thick / base_d
        d = r * width / base_d - rr
        if d < 1e-9:
            out.append((x * stretch, 0.0, 0.0, rr))
        else:
            out.extend([(x * stretch, d, 0.0, rr), (x * stretch, -d, 0.0, rr)])
    return tuple(out)


def smoother_spheres(n: int, base=NUT_SPHERES_MM) -> tuple:
    """A smoother clump: n spheres on the long axis with radii following the study clump's
    envelope (the outline of the union of its spheres, sampled at n equally spaced centres
    between the end centres; n odd keeps the 7.5 mm waist sphere at the centre)."""
    xs = np.array([x for x, *_ in base])
    rs = np.array([r for *_, r in base])
    centres = np.linspace(xs.min(), xs.max(), int(n))
    out = []
    for c in centres:
        # envelope of the union at x = c: max over spheres of sqrt(r^2 - (c - x)^2)
        inside = rs**2 - (c - xs) ** 2
        out.append((float(c), 0.0, 0.0, float(np.sqrt(inside.max()))))
    return tuple(out)


def _flattened(model: BenchModel, a: float) -> BenchModel:
    return model.updated(template_mm=flattened_spheres(a), template_name=f"nut-flat-{a:.3g}")


def _spread(model: BenchModel, a: float) -> BenchModel:
    return model.updated(size_sd=a * SIZE_SD, shape_sd=a * SHAPE_SD)


def _cohesion(model: BenchModel, a: float) -> BenchModel:
    spec = {**model.model, "cohesion": "sjkr"}
    return model.updated(model=spec, cohesion={"nut-nut": a, "nut-steel": a})


def _rolling_form(model: BenchModel, a: float) -> BenchModel:
    return model.updated(model={**model.model, "rolling": "epsd"})


def _lever(model: BenchModel, a: float) -> BenchModel:
    return model.updated(model={**model.model, "rolling_lever": "element"})


def _smoother(model: BenchModel, a: float) -> BenchModel:
    # magnitude: extra sphere pairs; 7 + 2 a spheres (a = 3: 13 spheres)
    n = 7 + 2 * int(round(a))
    return model.updated(template_mm=smoother_spheres(n), template_name=f"nut-{n}")


def _kernel(model: BenchModel, a: float) -> BenchModel:
    return model.updated(kernel={**dict(model.kernel), "gap_mm": a})


def _stacking_setting(section: str, key: str, value_of: Callable[[float], object] = float):
    """An effect that sets the stacking scene's ``key``: in ``overrides`` the value replaces the
    preset's, in ``added`` it is an increment to the preset's own value (resolved per preset by
    ``engine.scenes.bench.stacking_overrides``)."""
    def apply(model: BenchModel, a: float) -> BenchModel:
        st = dict(model.stacking)
        st[section] = {**dict(st.get(section, {}) or {}), key: value_of(a)}
        return model.updated(stacking=st)

    return apply


STACKING_ONLY = ALL_OBSERVABLES - BENCH_OBSERVABLES  # the stacking photograph's

for _effect in (
    Effect("flattened", "the real 15.1 x 12.8 mm cross-section instead of the axisymmetric "
           "15 x 15 mm clump (a 14-sphere, non-axisymmetric clump; magnitude 1 = as measured)",
           "fraction of the measured flattening", 1.0, (0.0, 1.5), _flattened,
           probe=0.4),
    Effect("spread", "nut-to-nut spread of size (sd 2.5 %) and cross-section (sd 3.5 %), the "
           "study's sds times the magnitude", "multiple of the study's sds", 1.0, (0.0, 3.0),
           _spread),
    Effect("cohesion", "weak moisture cohesion: simplified JKR attraction k pi R* d on every "
           "contact, which adds to the friction and rolling moment the contact holds",
           "J/m3", 2.0e4, (0.0, 2.0e5), _cohesion),
    Effect("rolling_form", "rolling resistance as EDEM type C (elastic-plastic spring-dashpot) "
           "instead of type A", "switch", 1.0, (0.0, 1.0), _rolling_form, categorical=True),
    Effect("lever", "type A lever arm = the element sphere's radius instead of the distance "
           "from the contact to the clump's centre of mass", "switch", 1.0, (0.0, 1.0),
           _lever, categorical=True),
    Effect("smoother", "a smoother clump: more spheres along the same outline (magnitude: "
           "extra sphere pairs, 3 = 13 spheres)", "sphere pairs", 3.0, (0.0, 6.0), _smoother),
    Effect("kernel", "kernel rattling inside the shell: a 6 mm kernel (1.0 g of the nut's "
           "2.08 g, restitution 0.2 on the shell; engine.scenes.bench.KERNEL_DEFAULTS) in a "
           "spherical cavity; magnitude: the gap between kernel and shell", "mm", 0.5,
           (0.0, 1.5), _kernel, frozenset({"drop.restitution", "roll.tan_tilt"})),
    Effect("fill_protocol", "the lab's fill instead of the simulated one: the tube filled "
           "flush to its rim (the `lab` preset's protocol) where the study's simulation "
           "generates 500 nuts and lets the surplus spill round the tube (`paper`)",
           "switch", 1.0, (0.0, 1.0),
           _stacking_setting("overrides", "fill_protocol", lambda a: "flush"), STACKING_ONLY,
           categorical=True),
    Effect("lift_speed", "the cylinder lifted faster than the protocol's speed (paper 0.05 "
           "m/s, quick 0.1 m/s; magnitude: m/s added)", "m/s", 0.05, (0.0, 0.5),
           _stacking_setting("added", "lift_speed"), STACKING_ONLY),
    Effect("angle_method", "the angle measured on the pile's surface profile instead of the "
           "side silhouette", "switch", 1.0, (0.0, 1.0),
           _stacking_setting("overrides", "angle_method", lambda a: "surface"), STACKING_ONLY,
           categorical=True),
):
    register_effect(_effect)
