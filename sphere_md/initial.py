"""Random initial states: N non-overlapping disks, uniform by area in the band, random velocity directions.

Placement (numpy, host side: it runs once per run, not in the hot loop):
  1. centres drawn uniformly by area in the part of the band a centre may occupy (z = cos(theta) uniform
     and phi uniform on the sphere; x, y uniform on the strip), |theta - pi/2| <= L - d_i / (2 R) for disk i;
  2. overlaps removed by minimising the soft-core energy sum (d'_ij - s_ij)^2 / 2 over the pairs closer than
     d'_ij = d_ij (1 + 1e-3), d_ij = (d_i + d_j) / 2 the contact distance (s_ij the geodesic distance), with
     FIRE (Bitzek et al., PRL 97, 170201 (2006)), each centre kept inside its own part of the band (clipped to
     it, outward velocity removed), until every geodesic distance is at least its contact distance d_ij.
     Candidate pairs come from a k-d tree on 3D chord positions (chord <= arc, so no overlapping pair is
     missed) with the largest diameter as the cutoff, kept as a Verlet list with a skin of 0.3 max(d_i).
This is a uniform random draw followed by a soft-core relaxation (the large-scale uniformity of the draw is
kept); it reaches area fractions up to MAX_AREA_FRACTION (0.82) in seconds for N = 10^4 (6 s of CPU time at
0.8 on the sphere, 3 s on the strip, measured in docs/results/core.md).  The area fraction is sum_i pi d_i^2 / 4
over the band's area.

Polydispersity: ``diameter`` may be one number (all disks alike, the paper's model) or one diameter per disk
[d]; :func:`bidisperse_diameters` draws a two-size mixture.  The mass defaults to m_i = d_i^2 [m] (the same
areal density as the paper's disk, m = 1 at d = 1).  Equal diameters take exactly the monodisperse path.
A 1.0:1.4 mixture in equal numbers at 0.8 takes 1.0 s (sphere) and 0.4 s (strip) of CPU time for N = 10^3,
8 s and 4 s for N = 10^4; it reaches 0.81 reliably, while at 0.815 a 400-disk strip jams for 3 of 8 seeds
(PlacementError).

Velocities: every disk gets speed ``speed`` in a uniformly random tangent direction.  With
``zero_momentum`` the rigid rotation about z (strip: the mean drift along the band) is removed and all
velocities are then scaled by one factor so that the RMS speed is still ``speed`` (like LAMMPS's
``velocity ... mom yes rot yes``).  Everything is reproducible from ``seed`` (numpy's PCG64).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from sphere_md.backend import default_float
from sphere_md.inputs import check_int, check_range
from sphere_md.params import Params
from sphere_md.state import State, make_state

MAX_AREA_FRACTION = 0.82
# What a forced run (--force) may ask of the placement: beyond it the packing cannot be placed at all.
FORCED_AREA_FRACTION = 0.9
_MAX_ITERATIONS = 20000
_SKIN = 0.3  # Verlet-list skin of the relaxation [d]


class PlacementError(ValueError):
    """The disks cannot be placed (too many for the band, or the relaxation did not converge)."""


def area_fraction(params: Params, n: int, diameter=1.0) -> float:
    """sum_i pi d_i^2 / 4 divided by the band's area (spherical zone, or strip 2 pi R x 2 R L).

    ``diameter``: one diameter for all ``n`` disks (N pi d^2 / 4), or an array of the ``n`` diameters [d].
    """
    radius, lat = float(params.radius), float(params.latitude)
    area = float(type(params.surface)(radius).zone_area(lat))
    if np.ndim(diameter) == 0:
        return n * math.pi * float(diameter)**2 / 4 / area
    d = np.asarray(diameter, np.float64)
    if d.shape != (n,):
        raise ValueError(f"diameter has shape {d.shape}; it must be one number or one diameter per disk ({n},)")
    return float(math.pi * np.sum(d * d) / 4 / area)


def bidisperse_diameters(n: int, d1: float, d2: float, fraction_small: float, rng: np.random.Generator) -> np.ndarray:
    """Diameters [d] of ``n`` disks, a number fraction ``fraction_small`` of them ``d1`` and the rest ``d2``.

    The count of ``d1`` disks is round(fraction_small n) (halves rounded up), exact to that rounding; the order
    is a random permutation drawn from ``rng``.  ``d1`` and ``d2`` must be positive, ``fraction_small`` in
    [0, 1] (the name follows the usual choice d1 < d2; the function does not require it).
    """
    n = check_int("n", n, 0)
    d1 = check_range("d1", d1, 0.0, None, low_open=True)
    d2 = check_range("d2", d2, 0.0, None, low_open=True)
    fraction_small = check_range("fraction_small", fraction_small, 0.0, 1.0)
    n1 = min(n, int(math.floor(fraction_small * n + 0.5)))
    diameters = np.full(n, d2, np.float64)
    diameters[:n1] = d1
    return rng.permutation(diameters)


def _diameters(n: int, diameter):
    """(scalar or None, per-disk array or None): the scalar path when every diameter is the same."""
    if np.ndim(diameter) == 0:
        return float(diameter), None
    d = np.asarray(diameter, np.float64)
    if d.shape != (n,):
        raise ValueError(f"diameter has shape {d.shape}; it must be one number or one diameter per disk ({n},)")
    if not np.all(np.isfinite(d) & (d > 0)):
        raise ValueError(f"every diameter must be positive and finite, got min {np.min(d, initial=np.inf):g}")
    if n and np.all(d == d[0]):
        return float(d[0]), None
    return None, d


def _relax(band, x, diameter, max_iterations=_MAX_ITERATIONS):
    """FIRE minimisation of the soft-core overlap energy; returns x with every pair at least d_ij apart.

    ``diameter``: one number, or the (N,) diameters (pair contact distance d_ij = (d_i + d_j) / 2).
    Returns None if it has not converged after ``max_iterations`` steps.  Unit masses and stiffness; the FIRE
    constants are the paper's (N_min 5, f_inc 1.1, f_dec 0.5, alpha 0.1, f_alpha 0.99), dt_max 0.5.
    """
    n = x.shape[0]
    per_disk = np.ndim(diameter) > 0
    d_max = float(np.max(diameter)) if per_disk else diameter
    target_max = d_max * (1 + 1e-3)  # push to a hair beyond contact, accept at contact
    skin = _SKIN * d_max
    v = np.zeros_like(x)
    dt, dt_max, alpha, n_positive = 0.1, 0.5, 0.1, 0
    ref = None
    for _ in range(max_iterations):
        if ref is None or np.max(band.displacement(x, ref)) > 0.5 * skin:
            pairs = cKDTree(band.chord_points(x)).query_pairs(target_max + skin, output_type="ndarray")
            i, j = pairs[:, 0], pairs[:, 1]
            if per_disk:
                contact = 0.5 * (diameter[i] + diameter[j])
                target = contact * (1 + 1e-3)
            else:
                contact, target = diameter, target_max
            ref = x.copy()
        s, t_ij, t_ji = band.pairs(x, i, j)
        if not np.any(s < contact):
            return x
        close = s < target
        overlap = (target - s)[close]
        force = np.empty_like(x)
        for k in range(x.shape[1]):
            force[:, k] = (np.bincount(i[close], -overlap * t_ij[close, k], n)
                           + np.bincount(j[close], -overlap * t_ji[close, k], n))
        power = np.sum(force * v)
        if power > 0:
            force_norm = np.sqrt(np.sum(force * force))
            v = (1 - alpha) * v + alpha * np.sqrt(np.sum(v * v)) * force / max(force_norm, 1e-300)
            n_positive += 1
            if n_positive > 5:
                dt, alpha = min(1.1 * dt, dt_max), 0.99 * alpha
        else:
            v[:] = 0.0
            dt, alpha, n_positive = 0.5 * dt, 0.1, 0
        v = v + dt * force
        x, v = band.move(x, v, dt)
    return None


def place_disks(params: Params, n: int, rng: np.random.Generator, diameter=1.0,
                max_area_fraction: float = MAX_AREA_FRACTION):
    """(theta, phi) of ``n`` non-overlapping disks in the band; raises PlacementError if impossible.

    ``diameter`` [d]: one number for all disks, or an (n,) array of per-disk diameters.  Every centre ends at
    least d_i / 2 inside the band and every pair at least (d_i + d_j) / 2 apart (geodesic distance).
    """
    radius, lat = float(params.radius), float(params.latitude)
    scalar, per_disk = _diameters(n, diameter)
    sizes = scalar if per_disk is None else per_disk
    fraction = area_fraction(params, n, sizes)
    if fraction > max_area_fraction:
        what = f"diameter {scalar:g}" if per_disk is None else \
            f"diameters {np.min(per_disk):g} to {np.max(per_disk):g}"
        raise PlacementError(
            f"{n} disks of {what} fill {fraction:.3f} of the band's area, above the placement "
            f"limit {max_area_fraction}; use at most {int(max_area_fraction / fraction * n)} disks or a wider band")
    surface = type(params.surface)(radius)
    half = surface.placement_half(lat, sizes)
    if np.any(half < 0):
        d_max = float(np.max(sizes))
        raise PlacementError(f"the band ({2 * radius * lat:.3g} d wide) is narrower than one disk diameter ({d_max:g})")
    theta_lo, theta_hi = np.pi / 2 - half, np.pi / 2 + half
    band = surface.placement_region(half)
    theta = band.sample_theta(rng, half, n)
    phi = rng.uniform(0.0, 2 * np.pi, n)
    if n < 2:
        return theta, phi
    x = _relax(band, band.points(theta, phi), sizes)
    if x is None:
        raise PlacementError(f"could not place {n} disks without overlap (area fraction {fraction:.3f}); "
                             "use fewer disks or a wider band")
    theta, phi = band.chart(x)
    return np.clip(theta, theta_lo, theta_hi), phi


def random_velocities(params: Params, theta, rng: np.random.Generator, speed: float, zero_momentum: bool,
                      phi=None):
    """(v_theta, v_phi): speed ``speed`` in uniformly random tangent directions (see the module docstring).

    With ``zero_momentum`` the surface removes the rigid rotation its dynamics conserve (L_z on the band, P_x on
    the strip; ``phi`` is needed where it removes more than L_z), then the RMS speed is restored."""
    n = theta.shape[0]
    angle = rng.uniform(0.0, 2 * np.pi, n)
    v_theta, v_phi = speed * np.cos(angle), speed * np.sin(angle)
    if zero_momentum and n > 1:
        surface = type(params.surface)(float(params.radius))
        v_theta, v_phi = surface.host_remove_rotation(np.asarray(theta, np.float64), phi, v_theta, v_phi)
        rms = np.sqrt(np.mean(v_theta**2 + v_phi**2))
        if rms > 0:
            v_theta, v_phi = v_theta * speed / rms, v_phi * speed / rms
    return v_theta, v_phi


def bidisperse_diameters_for(values, n: int, seed: int) -> np.ndarray:
    """The (n,) diameters [d] of ``sphere-md run --bidisperse D1:D2:FRAC --seed SEED`` (``values`` = (D1, D2,
    FRAC)), and of the replica of a sweep whose seed is SEED.

    Drawn by :func:`bidisperse_diameters` from the stream
    ``numpy.random.default_rng(numpy.random.SeedSequence(seed).spawn(1)[0])``, a child of the seed independent
    of the placement's stream (``default_rng(seed)``), so sizes are not correlated with positions.
    """
    rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(1)[0])
    return bidisperse_diameters(n, *values, rng)


def random_state(params: Params, n: int, *, seed: int = 0, speed: float = 1.0, zero_momentum: bool = False,
                 diameter=1.0, mass=None, dtype=None, max_area_fraction: float = MAX_AREA_FRACTION) -> State:
    """A reproducible random State of ``n`` disks for ``params`` (see the module docstring).

    ``diameter`` [d]: one number or an (n,) array (e.g. from :func:`bidisperse_diameters`); ``mass`` [m]: one
    number or an (n,) array, by default d_i^2 (same areal density as the paper's disk: m = 1 at d = 1).
    ``max_area_fraction`` above the default is for forced runs (``--force``): placement may then fail.
    """
    rng = np.random.default_rng(seed)
    theta, phi = place_disks(params, n, rng, diameter, max_area_fraction)
    v_theta, v_phi = random_velocities(params, theta, rng, speed, zero_momentum, phi)
    dtype = dtype or default_float()
    diameters = np.broadcast_to(np.asarray(diameter, np.float64), (n,))
    masses = diameters**2 if mass is None else np.broadcast_to(np.asarray(mass, np.float64), (n,))
    return make_state(theta, phi, v_theta, v_phi, diameter=diameters, mass=masses, dtype=dtype)


def pad_state(state: State, n_total: int) -> State:
    """Pad to ``n_total`` slots with inactive, motionless disks parked on the equator (masked everywhere)."""
    extra = n_total - state.n
    if extra < 0:
        raise ValueError(f"cannot pad {state.n} disks down to {n_total}")

    def pad(x, value):      # on the host: a placed state is host data, and eager jnp would compile a program a field
        x = np.asarray(x)
        return np.concatenate([x, np.full((extra,), value, x.dtype)])

    return State(pad(state.theta, np.pi / 2), pad(state.phi, 0.0), pad(state.v_theta, 0.0), pad(state.v_phi, 0.0),
                 pad(state.active, False), pad(state.diameter, 1.0), pad(state.mass, 1.0),
                 None if state.omega is None else pad(state.omega, 0.0))
