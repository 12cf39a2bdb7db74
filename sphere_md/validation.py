"""One validation layer for parameters, geometry and run options, shared by the Python API and the CLI.

Two kinds of checks:
* validity (never bypassed): type, finiteness and range of every value, and geometry that makes sense
  (a band at least one diameter wide, a disk smaller than half a great circle, room between the band and the
  poles);
* accuracy (bypassed by ``force=True`` / ``--force``, with a warning): dt <= t_c / 10 for the actual K_n,
  gamma_n and masses, and the placement's area-fraction limit.
Every failure raises :class:`InputError` with one sentence naming the value and the allowed range.
"""

from __future__ import annotations

import math
import warnings

import jax
import numpy as np

from sphere_md.ablations import ABLATION_RULES
from sphere_md.contact_laws import CONTACT_LAWS as REGISTERED_LAWS
from sphere_md.contact_laws import damped_oscillator_time
from sphere_md.initial import FORCED_AREA_FRACTION, MAX_AREA_FRACTION, area_fraction
from sphere_md.inputs import InputError, _number, check_int, check_range  # noqa: F401  (re-exported)
from sphere_md.params import (
    ABLATIONS,
    Params,
    contact_time,
    pair_contact_time,
    wall_damping,
)


def validate_params(params: Params) -> Params:
    """Check every field of ``params`` (validity only); returns it unchanged."""
    radius = check_range("radius", params.radius, 0.0, None, low_open=True)
    lat_deg = math.degrees(_number("latitude", params.latitude))
    check_range("latitude (degrees)", lat_deg, 0.0, 90.0, low_open=True, high_open=True)
    check_range("k_n", params.k_n, 0.0, None, low_open=True)
    check_range("gamma_n", params.gamma_n, 0.0)
    check_range("gamma_s", params.gamma_s, 0.0)
    check_range("mu", params.mu, 0.0)
    low_e = 0.05 if params.clamp_normal else 0.0
    check_range("wall_restitution", params.wall_restitution, low_e, 1.0, low_open=not params.clamp_normal)
    check_range("gravity", params.gravity)
    check_range("drive_amplitude", params.drive_amplitude, 0.0)
    check_range("drive_frequency", params.drive_frequency, 0.0)
    if params.contact_law not in REGISTERED_LAWS:     # the registry, laws added by contact_laws.register included
        raise InputError(f"contact_law must be one of {', '.join(REGISTERED_LAWS)}, got {params.contact_law!r}")
    if params.ablation not in ABLATIONS:
        raise InputError(f"ablation must be one of {', '.join(ABLATIONS)}, got {params.ablation!r}")
    if params.ablation != "none" and params.spin:
        raise InputError(f"the ablation {params.ablation!r} is a mistake of the paper's model, which has no spin: "
                         "drop --spin or use --ablation none")
    lat = math.radians(lat_deg)
    width = 2 * radius * lat
    surface = params.surface
    if surface.walls and width < 1.0:
        raise InputError(f"the band must be at least one disk diameter wide: 2 R latitude = {width:.4g} d "
                         f"(radius {radius:g}, latitude {lat_deg:g} deg); widen it")
    if not surface.walls and params.drive_amplitude:
        raise InputError(f"the surface {surface.name!r} has no walls to vibrate: drive_amplitude must be 0, got "
                         f"{float(params.drive_amplitude):g}")
    if surface.curved and radius <= 1.0 / math.pi:
        raise InputError(f"radius must exceed d / pi = {1 / math.pi:.4f} so a disk is smaller than half a "
                         f"great circle, got {radius:g}")
    if surface.curved and surface.walls:
        pole_gap = radius * (math.pi / 2 - lat)
        if pole_gap < 1.0:
            raise InputError(f"latitude {lat_deg:g} deg leaves {pole_gap:.3g} d between the parallels and the poles "
                             f"at radius {radius:g}; it must leave at least one diameter (latitude <= "
                             f"{math.degrees(math.pi / 2 - 1 / radius):.3g} deg)")
        if params.drive_amplitude and float(params.drive_amplitude) >= pole_gap:
            raise InputError(f"drive_amplitude {float(params.drive_amplitude):g} must be below the gap to the pole "
                             f"({pole_gap:.3g} d)")
    return params


def check_ablation_integrator(ablation: str, integrator: str) -> None:
    """Refuse an ablation that ``integrator`` cannot carry (norm-kept-projection: Verlet only, its extra power
    ~ dt has no continuous-time form for Gear)."""

    if ablation in ABLATION_RULES and ABLATION_RULES[ablation].verlet_only and not integrator.startswith("verlet"):
        raise InputError(f"the {ablation} ablation is a velocity rewrite of Verlet's kicks with no continuous-time "
                         f"form: use --integrator verlet, not {integrator!r}")


def check_surface_integrator(params: Params, integrator: str) -> None:
    """Gear integrates the surface's generalized coordinates: refuse it on a surface without a global chart."""
    if integrator == "gear" and not params.surface.gear_coordinates:
        raise InputError(f"--integrator gear integrates (theta, phi), which are singular at the poles the surface "
                         f"{params.surface.name!r} crosses: use --integrator verlet (it works on the embedding)")


def validate_run_options(steps, dt, record_every, n=None, speed=None):
    """Check the run options; returns (steps, dt, record_every) as int, float, int."""
    # any steps >= 0: the last record closes a shorter interval when steps is not a multiple of record_every,
    # and steps = 0 records the initial state alone (sphere_md.records)
    steps = check_int("steps", steps, 0)
    record_every = check_int("record_every", record_every, 1)
    dt = check_range("dt", dt, 0.0, None, low_open=True)
    if n is not None:
        check_int("n", n, 1)
    if speed is not None:
        check_range("speed", speed, 0.0)
    return steps, dt, record_every


# One program for the check's contact time (eagerly it is ~15 small operations, each compiled at a cold start).
_contact_time_jit = jax.jit(contact_time)


def check_time_step(params: Params, dt: float, force: bool = False, mass=None):
    """Accuracy check dt <= t_c / 10 (t_c the shortest contact time); t_c / 50 is advised.

    ``mass``: per-disk masses (polydisperse disks), else all 1.  The contact time shortens as the mass falls: a
    pair (m_i, m_j) has the reduced mass m_e / 2 with m_e = 2 m_i m_j / (m_i + m_j) and a dashpot m_e gamma_n,
    so omega0^2 = 2 K_n / m_e, beta = gamma_n, and t_c = pair_contact_time(params, m_e); a disk of mass m on a
    wall has omega0^2 = K_n / m and beta = gamma_w / 2.  The shortest are the pair of the two lightest disks
    (the smallest pair effective mass) and the lightest disk on a wall.  With every m = 1 this is
    contact_time(params).  Returns t_c; InputError (or, forced, a warning) above the limit.
    """

    detail = ""
    if mass is None:
        t_c = float(_contact_time_jit(params))
    else:
        m = np.sort(np.asarray(mass, np.float64).reshape(-1))
        m_pair = float(2 * m[0] * m[1] / (m[0] + m[1])) if m.size > 1 else float(m[0])
        t_pair = float(pair_contact_time(params, m_pair))
        t_wall = float(damped_oscillator_time(params.k_n / float(m[0]), wall_damping(params) / 2.0))
        t_c = min(t_pair, t_wall)
        detail = (f" of the lightest disks (smallest pair effective mass m_e = {m_pair:.3g}, smallest mass "
                  f"{m[0]:.3g}")
    if dt > t_c / 10:
        opening = f"{detail};" if detail else " ("
        message = (f"dt = {dt:g} is above t_c / 10 = {t_c / 10:.3g} for the contact time t_c = {t_c:.3g}{opening}"
                   f"{' ' if detail else ''}k_n = {float(params.k_n):g}, gamma_n = {float(params.gamma_n):g}); "
                   f"use dt <= {t_c / 50:.2g} (t_c / 50), or --force")
        if not force:
            raise InputError(message)
        warnings.warn(message + " (forced)", stacklevel=2)
    return t_c


def check_packing(params: Params, n: int, force: bool = False, diameter: float = 1.0):
    """Accuracy check: the placement's area-fraction limit (forced runs try anyway, with a warning, up to
    FORCED_AREA_FRACTION, beyond which no placement can succeed: an error then, forced or not)."""

    fraction = area_fraction(params, n, diameter)
    if force and fraction > FORCED_AREA_FRACTION:
        raise InputError(f"n = {n} disks fill {fraction:.3f} of the band's area, above {FORCED_AREA_FRACTION}, "
                         f"where no placement succeeds even with --force: use n <= "
                         f"{int(FORCED_AREA_FRACTION / fraction * n)} or a wider band")
    if fraction > MAX_AREA_FRACTION:
        message = (f"n = {n} disks fill {fraction:.3f} of the band's area, above the placement limit "
                   f"{MAX_AREA_FRACTION}: use n <= {int(MAX_AREA_FRACTION / fraction * n)} or a wider band")
        if not force:
            raise InputError(message)
        warnings.warn(message + " (forced)", stacklevel=2)
    return fraction


def validate_all(params: Params, *, n: int, steps: int, dt: float, record_every: int, speed: float = 1.0,
                 force: bool = False):
    """Everything a run needs checked before it starts; returns (steps, dt, record_every)."""
    validate_params(params)
    steps, dt, record_every = validate_run_options(steps, dt, record_every, n, speed)
    check_time_step(params, dt, force)
    check_packing(params, n, force)
    return steps, dt, record_every
