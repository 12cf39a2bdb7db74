"""The studies of a reproduction grid as data: which sweeps each one runs (its *parts*), and how.

A :class:`Part` is one call of :func:`sphere_md.sweeps.sweep` (radii x ns x replicas, one compiled program);
a :class:`Study` is the parts whose members form one table (:mod:`sphere_md.studies.claims`): a radius sweep
(one part, or one per radius when N follows the area), a number sweep (one part per N: padding every member
to the largest N would cost max(N) for all), the gravity-off sphere and strip, the readings, and the dt / 2
float64 reruns that measure each sweep's noise floor.  :func:`studies` lists them in run order.
"""

from __future__ import annotations

import dataclasses
import math

from sphere_md.ablations import VERLET_ONLY
from sphere_md.studies import plan


@dataclasses.dataclass(frozen=True)
class Part:
    """One sweep: Params changes (latitude in radians), grid, run options (x64 parts run in a subprocess)."""

    changes: tuple          # ((name, value), ...): Params.replace arguments
    radii: tuple
    ns: tuple
    replicas: int
    steps: int
    dt: float
    record_every: int
    speed: float = 1.0
    zero_momentum: bool = True
    band_width: float | None = None
    trajectory: bool = True
    x64: bool = False
    seed: int = 0
    integrator: str = "verlet"

    def to_dict(self) -> dict:
        out = dataclasses.asdict(self)
        out["changes"] = [list(c) for c in self.changes]
        out["radii"], out["ns"] = list(self.radii), list(self.ns)
        return out

    @staticmethod
    def from_dict(spec: dict) -> Part:
        spec = dict(spec)
        spec["changes"] = tuple(tuple(c) for c in spec["changes"])
        spec["radii"], spec["ns"] = tuple(spec["radii"]), tuple(spec["ns"])
        return Part(**spec)


@dataclasses.dataclass(frozen=True)
class Study:
    name: str
    value_dim: str          # "radius" or "n": what each member stands for in its trend
    parts: tuple
    split: bool = True      # compute the free / interacting split (needs trajectory parts)
    column: str = "none"    # the model column: "none" (correct) or the ablation's name
    reading: str = ""       # the reading of the paper's words this study belongs to ("" = the main grid)


def _changes(**kw) -> tuple:
    return tuple(sorted(kw.items()))


def area_fraction_n(radius: float, latitude: float, fraction: float) -> int:
    """N that covers ``fraction`` of the band's area 4 pi R^2 sin(L) with unit disks (area pi / 4 each)."""
    return max(2, int(round(fraction * 4 * math.pi * radius**2 * math.sin(latitude) / (math.pi / 4))))


def strip_of_equal_area(radius: float, latitude: float) -> tuple:
    """(R', L') of the flat strip with the band's width 2 R L and area 4 pi R^2 sin L: length 2 pi R sin(L) / L."""
    strip_radius = radius * math.sin(latitude) / latitude
    return strip_radius, radius * latitude / strip_radius


def _steps(duration, dt, record_every):
    return int(round(duration / dt / record_every)) * record_every


def _radius_study(grid, protocol, ablation, replicas, changes=(), duration=None, radii=None, name=None,
                  reading="", speed=1.0):
    duration = duration or grid.duration
    radii = tuple(radii or grid.radii)
    base = dict(replicas=replicas, steps=_steps(duration, grid.dt, grid.record_every), dt=grid.dt,
                record_every=grid.record_every, speed=speed)
    ch = _changes(ablation=ablation, **dict(changes))
    if protocol == "latitude":
        parts = (Part(ch, radii, (grid.n_fixed,), **base),)
    elif protocol == "band_width":
        parts = (Part(ch, radii, (grid.n_fixed,), band_width=grid.band_width, **base),)
    else:
        latitude = dict(changes).get("latitude", math.radians(45.0))
        parts = tuple(Part(ch, (r,), (area_fraction_n(r, latitude, grid.area_fraction),), **base) for r in radii)
    return Study(name or plan.radius_study_name(protocol, ablation), "radius", parts, column=ablation,
                 reading=reading)


def _number_study(grid, ablation, replicas, changes=(), duration=None, ns=None, name=None, reading="", speed=1.0):
    duration = duration or grid.duration
    ch = _changes(ablation=ablation, **dict(changes))
    parts = tuple(Part(ch, (grid.radius_fixed,), (n,), replicas, _steps(duration, grid.dt, grid.record_every),
                       grid.dt, grid.record_every, speed=speed) for n in (ns or grid.ns))
    return Study(name or plan.number_study_name(ablation), "n", parts, column=ablation, reading=reading)


def rerun_of(study: Study) -> Study:
    """The noise-floor rerun: the slowest part's largest value, RERUN_REPLICAS replicas, dt / 2, float64."""
    last = study.parts[-1]
    value_radii = (max(last.radii),) if study.value_dim == "radius" else last.radii
    value_ns = last.ns if study.value_dim == "radius" else (max(last.ns),)
    part = dataclasses.replace(last, radii=value_radii, ns=value_ns, replicas=plan.RERUN_REPLICAS,
                               steps=2 * last.steps, dt=last.dt / 2, record_every=2 * last.record_every, x64=True)
    return Study(f"{study.name}__rerun", study.value_dim, (part,), column=study.column, reading=study.reading)


def gravity_off_studies(grid, ablation="none") -> list:
    """The sphere with gravity off and (for the correct model) the strip of the same area and N."""
    latitude = math.radians(45.0)
    steps = _steps(grid.gravity_off_duration, grid.dt, grid.record_every)
    sphere = Part(_changes(ablation=ablation, gravity=0.0), tuple(grid.gravity_off_radii), (grid.n_fixed,),
                  grid.replicas, steps, grid.dt, grid.record_every, trajectory=False)
    suffix = "" if ablation == "none" else f"__{ablation}"
    out = [Study(f"gravity_off_sphere{suffix}", "radius", (sphere,), split=False, column=ablation)]
    if ablation == "none":
        strip_radii = tuple(strip_of_equal_area(r, latitude)[0] for r in grid.gravity_off_radii)
        strip_latitude = strip_of_equal_area(1.0, latitude)[1]
        strip = dataclasses.replace(sphere, changes=_changes(ablation="none", gravity=0.0, flat=True,
                                                             latitude=strip_latitude), radii=strip_radii)
        out.append(Study("gravity_off_strip", "radius", (strip,), split=False))
    return out


def reading_slug(reading: str) -> str:
    return "".join(ch if ch.isalnum() else "_" for ch in reading).strip("_").replace("__", "_")


def reading_studies(grid) -> list:
    out = []
    for reading in grid.readings:
        changes, speed = plan.READINGS[reading]
        slug = reading_slug(reading)
        kw = dict(changes=tuple(changes.items()), duration=grid.reading_duration, reading=reading, speed=speed)
        out.append(_radius_study(grid, "latitude", "none", grid.reading_replicas, radii=grid.reading_radii,
                                 name=f"reading__{slug}__radius", **kw))
        out.append(_number_study(grid, "none", grid.reading_replicas, ns=grid.reading_ns,
                                 name=f"reading__{slug}__number", **kw))
    return out


VARIANTS = ("halfdt", "gear")


def variant_name(base: str, variant: str) -> str:
    """The study of ``base``'s smallest and largest members rerun at dt / 2 ("halfdt") or with Gear ("gear")."""
    return f"{base}__{variant}"


def variant_studies(grid, study: Study) -> list:
    """The dt / 2 and Gear reruns of ``study``'s smallest and largest values (``grid.variant_replicas``
    replicas, the same seeds, float32); no Gear study for an ablation Gear cannot carry."""

    out = []
    for variant in VARIANTS:
        if variant == "gear" and study.column in VERLET_ONLY:
            continue
        parts = []
        for part in study.parts:
            values = dict(radii=(min(part.radii), max(part.radii))) if study.value_dim == "radius" else {}
            if study.value_dim == "n" and part.ns[0] not in (min(grid.ns), max(grid.ns)):
                continue
            if variant == "halfdt":
                change = dict(dt=part.dt / 2, steps=2 * part.steps, record_every=2 * part.record_every)
            else:
                change = dict(integrator="gear")
            parts.append(dataclasses.replace(part, replicas=grid.variant_replicas, **values, **change))
        out.append(Study(variant_name(study.name, variant), study.value_dim, tuple(parts), column=study.column))
    return out


def _mechanism_order(grid, main, gravity_off, ablations, ablations_off) -> list:
    """The mechanism grid's order: the paper's own protocols first for every model (the fixed-latitude radius
    sweeps of all models, then their N sweeps, then gravity off), then their dt / 2 and Gear variants (the
    plateau-vs-dt row and the paper's fourth check, at a third of a sweep's cost each), then the fixed-band-width
    sweeps (the costliest)."""
    # every model's fixed-latitude sweep before any N sweep, so that a grid stopped early compares all models
    first = ([s for s in main + ablations if s.name.startswith("radius_latitude")]
             + [s for s in main + ablations if s.name.startswith("number")])
    later = [s for s in main + ablations if s.name.startswith("radius_band_width")]
    variants = [v for s in first for v in variant_studies(grid, s)]
    return first + gravity_off + ablations_off + variants + later


def studies(grid) -> list:
    """Every study of ``grid`` in run order: what the correct model's rows need first (main sweeps, gravity off,
    their reruns), then the readings, then the ablations with their reruns, so that an interrupted grid has
    judged the paper's claims before it spends time on the mistakes (a grid with variants: _mechanism_order)."""
    main = [_radius_study(grid, p, "none", grid.replicas) for p in grid.main_protocols]
    main.append(_number_study(grid, "none", grid.replicas))
    ablations = []
    for ablation in grid.ablations:
        for protocol in grid.ablation_protocols:
            ablations.append(_radius_study(grid, protocol, ablation, grid.ablation_replicas))
        ablations.append(_number_study(grid, ablation, grid.ablation_replicas))
    gravity_off = gravity_off_studies(grid)
    ablations_off = [s for ablation in grid.ablations for s in gravity_off_studies(grid, ablation)]
    chosen = plan.RERUN_STUDIES.get(grid.name)
    reruns = [rerun_of(s) for s in main if chosen is None or s.name in chosen]
    ablation_reruns = [rerun_of(s) for s in ablations if chosen is None or s.name in chosen]
    if grid.variant_replicas:
        return _mechanism_order(grid, main, gravity_off, ablations, ablations_off) + reruns + ablation_reruns
    return main + gravity_off + reruns + reading_studies(grid) + ablations + ablations_off + ablation_reruns
