"""The members of a sweep grid: parsing and checking the grid, each member's Params (its radius and latitude) and
its initial state drawn exactly as a single run would (``random_state`` at the member's own radius and n, seed
``seed + replica``), padded to the largest n with :func:`sphere_md.initial.pad_state` and stacked along a
leading member axis for :mod:`sphere_md.ensembles`.
"""

from __future__ import annotations

import dataclasses
import math
import warnings

import jax
import numpy as np

from sphere_md.backend import default_float
from sphere_md.initial import (
    MAX_AREA_FRACTION,
    area_fraction,
    bidisperse_diameters,
    bidisperse_diameters_for,
    pad_state,
    random_state,
)
from sphere_md.params import LEAF_NAMES, Params
from sphere_md.state import State
from sphere_md.validation import (
    InputError,
    check_int,
    check_range,
    check_time_step,
    validate_params,
)

_STATE_FIELDS = ("theta", "phi", "v_theta", "v_phi", "active", "diameter", "mass")


def _parse_grid(radii, ns, replicas):
    radii = [check_range("radius", r, 0.0, None, low_open=True) for r in np.atleast_1d(radii).tolist()]
    ns = [check_int("n", n, 1) for n in np.atleast_1d(ns).tolist()]
    replicas = check_int("replicas", replicas, 1)
    if not radii or not ns:
        raise InputError("a sweep needs at least one radius and one n")
    for name, values in (("radii", radii), ("n", ns)):
        if len(set(values)) != len(values):
            raise InputError(f"the {name} of a sweep must be distinct, got {', '.join(f'{v:g}' for v in values)}")
    return radii, ns, replicas


def member_latitude(params: Params, radius: float, band_width: float | None) -> float:
    """The latitude [rad] of the members at ``radius``: params.latitude, or W / 2R for a band width W.

    W / 2R goes through degrees exactly as ``sphere-md run --band-width`` computes it, so a member's
    latitude, and hence its initial state, is bitwise that of the corresponding single run.
    """
    if band_width is None:
        return params.latitude
    return math.radians(math.degrees(float(band_width) / (2.0 * radius)))


def member_params(params: Params, radii, band_width=None) -> list[Params]:
    """The scalar Params of each radius (radius and, with a band width, latitude replaced)."""
    return [params.replace(radius=r, latitude=member_latitude(params, r, band_width)) for r in radii]


def check_grid(params: Params, radii, ns, *, dt=None, band_width=None, force=False,
               max_area_fraction=MAX_AREA_FRACTION, bidisperse=None):
    """Validity (and, unless forced, accuracy) of every radius of a sweep, and that every n fits every radius.

    ``bidisperse`` (D1, D2, FRAC): the dt check takes the lightest disk present (m = d^2) and the area fraction
    the n disks' sizes (their counts, hence their area, do not depend on the seed).
    Raises InputError naming the offending radius or n and what would fit.
    """
    if band_width is not None:
        check_range("band_width", band_width, 0.0, None, low_open=True)
    per_radius = member_params(params, radii, band_width)
    for radius, p in zip(radii, per_radius, strict=True):
        try:
            validate_params(p)
        except InputError as exc:
            raise InputError(f"radius {radius:g}: {exc}") from None
    def sizes(n):
        if bidisperse is None:
            return 1.0
        return bidisperse_diameters(n, *bidisperse, np.random.default_rng(0))   # only the counts matter here

    if dt is not None:
        # the contact time does not depend on the geometry, only on the lightest disk
        mass = None if bidisperse is None else np.concatenate([np.asarray(sizes(n)) ** 2 for n in ns])
        check_time_step(per_radius[0], dt, force, mass=mass)
    limit = 0.9 if force else max_area_fraction
    for radius, p in zip(radii, per_radius, strict=True):
        for n in ns:
            fraction = area_fraction(p, n, sizes(n))
            if fraction > limit:
                fit = int(limit / fraction * n)
                raise InputError(f"n = {n} disks do not fit radius {radius:g}: they fill {fraction:.3f} of the "
                                 f"band's area, above the limit {limit}; use n <= {fit} at that radius or drop it")
            if fraction > max_area_fraction:
                warnings.warn(f"n = {n} disks fill {fraction:.3f} of the band at radius {radius:g}, above the "
                              f"placement limit {max_area_fraction} (forced)", stacklevel=2)
    return per_radius


def initial_states(params: Params, radii, ns, replicas: int, *, seed: int = 0, speed: float = 1.0,
                   zero_momentum: bool = False, band_width=None, dtype=None,
                   max_area_fraction: float = MAX_AREA_FRACTION, bidisperse=None):
    """Batched Params (leaves of shape (M,)) and batched State ((M, N_max)) of every member of a sweep.

    Members are ordered (radius, n, replica) row-major, M = len(radii) * len(ns) * replicas.  Replica r is
    ``random_state(params_at_radius, n, seed=seed + r, speed=speed, zero_momentum=zero_momentum)`` (drawn at
    its own n), then padded to N_max = max(ns) with inactive slots: bitwise what ``sphere-md run --seed
    seed+r`` with that radius and n draws.  ``bidisperse`` (D1, D2, FRAC): each member's diameters are those of
    ``sphere-md run --bidisperse D1:D2:FRAC --seed seed+r`` (:func:`sphere_md.initial.bidisperse_diameters_for`),
    masses d_i^2, so the sizes differ between replicas as between single runs.
    """
    dtype = dtype or default_float()
    n_max = max(ns)
    per_radius = member_params(params, radii, band_width)
    states, leaves = [], {name: [] for name in LEAF_NAMES}
    for p in per_radius:
        for n in ns:
            for r in range(replicas):
                diameter = 1.0 if bidisperse is None else bidisperse_diameters_for(bidisperse, n, seed + r)
                state = random_state(p, n, seed=seed + r, speed=speed, zero_momentum=zero_momentum, dtype=dtype,
                                     max_area_fraction=max_area_fraction, diameter=diameter)
                states.append(jax.device_get(pad_state(state, n_max)))
                for name in LEAF_NAMES:
                    leaves[name].append(float(getattr(p, name)))
    batched_state = State(*(np.stack([np.asarray(getattr(s, f)) for s in states]) for f in _STATE_FIELDS))
    batched_params = dataclasses.replace(params, **{k: np.asarray(v, np.float64) for k, v in leaves.items()})
    return batched_params, batched_state


