"""Random initial states: N non-overlapping disks, uniform by area in the band, random velocity directions.

Placement (numpy, host side: it runs once per run, not in the hot loop):
  1. centres drawn uniformly by area in the part of the band a centre may occupy (z = cos(theta) uniform
     and phi uniform on the sphere; x, y uniform on the strip), |theta - pi/2| <= L - d / (2 R);
  2. overlaps removed by iterated pairwise separation (each overlapping pair moved apart along its geodesic,
     centres kept inside the band), with candidate pairs from a k-d tree on 3D chord positions (chord <= arc,
     so no overlapping pair is missed), until every geodesic distance is at least the contact distance.
This is random sequential placement followed by a soft-core relaxation; it reaches area fractions up to
MAX_AREA_FRACTION (0.82) in seconds for N = 10^4.  The area fraction is N pi d^2 / 4 over the band's area.

Velocities: every disk gets speed ``speed`` in a uniformly random tangent direction.  With
``zero_momentum`` the rigid rotation about z (strip: the mean drift along the band) is removed and all
velocities are then scaled by one factor so that the RMS speed is still ``speed`` (like LAMMPS's
``velocity ... mom yes rot yes``).  Everything is reproducible from ``seed`` (numpy's PCG64).
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np
from scipy.spatial import cKDTree

from sphere_md.params import Params
from sphere_md.state import State, make_state

MAX_AREA_FRACTION = 0.82
_MAX_SWEEPS = 20000


class PlacementError(ValueError):
    """The disks cannot be placed (too many for the band, or the relaxation did not converge)."""


def area_fraction(params: Params, n: int, diameter: float = 1.0) -> float:
    """N pi d^2 / 4 divided by the band's area (spherical zone, or strip 2 pi R x 2 R L)."""
    radius, lat = float(params.radius), float(params.latitude)
    area = 2 * math.pi * radius * 2 * radius * lat if params.flat else 4 * math.pi * radius**2 * math.sin(lat)
    return n * math.pi * diameter**2 / 4 / area


def _chord_points(theta, phi, radius, flat):
    """3D points whose Euclidean distance never exceeds the geodesic distance (for the k-d tree)."""
    if flat:  # the strip wrapped on a cylinder of radius R: chord <= arc along x, exact across
        y = radius * (np.pi / 2 - theta)
        return np.stack([radius * np.cos(phi), radius * np.sin(phi), y], -1)
    return radius * np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], -1)


def _pair_separation(theta, phi, i, j, radius, flat):
    """Exact distance of pairs (i, j) and the displacement of i away from j, in (d_theta_arc, d_phi_arc)."""
    if flat:
        period = 2 * np.pi * radius
        dx = radius * (phi[j] - phi[i])
        dx -= period * np.round(dx / period)
        dy = radius * (theta[j] - theta[i])  # arc along e_theta
        s = np.hypot(dx, dy)
        return s, dy, dx
    n = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], -1)
    ni, nj = n[i], n[j]
    cross = np.cross(ni, nj)
    sin_a = np.linalg.norm(cross, axis=-1)
    s = radius * np.arctan2(sin_a, np.sum(ni * nj, -1))
    t_ij = np.cross(cross / np.maximum(sin_a, 1e-300)[:, None], ni)
    e_theta = np.stack([np.cos(theta[i]) * np.cos(phi[i]), np.cos(theta[i]) * np.sin(phi[i]), -np.sin(theta[i])], -1)
    e_phi = np.stack([-np.sin(phi[i]), np.cos(phi[i]), np.zeros_like(phi[i])], -1)
    return s, np.sum(t_ij * e_theta, -1) * s, np.sum(t_ij * e_phi, -1) * s


def place_disks(params: Params, n: int, rng: np.random.Generator, diameter: float = 1.0,
                max_area_fraction: float = MAX_AREA_FRACTION):
    """(theta, phi) of ``n`` non-overlapping disks in the band; raises PlacementError if impossible."""
    radius, lat, flat = float(params.radius), float(params.latitude), bool(params.flat)
    fraction = area_fraction(params, n, diameter)
    if fraction > max_area_fraction:
        raise PlacementError(
            f"{n} disks of diameter {diameter:g} fill {fraction:.3f} of the band's area, above the placement "
            f"limit {max_area_fraction}; use at most {int(max_area_fraction / fraction * n)} disks or a wider band")
    margin = diameter / (2 * radius)
    half = lat - margin
    if half < 0:
        raise PlacementError(f"the band ({2 * radius * lat:.3g} d wide) is narrower than one disk diameter ({diameter:g})")
    theta_lo, theta_hi = np.pi / 2 - half, np.pi / 2 + half
    if flat:
        theta = np.pi / 2 - rng.uniform(-half, half, n)
    else:
        theta = np.arccos(rng.uniform(np.cos(theta_hi), np.cos(theta_lo), n))
    phi = rng.uniform(0.0, 2 * np.pi, n)
    if n < 2:
        return theta, phi
    target = diameter * (1 + 1e-3)  # push to a hair beyond contact, accept at contact
    for _ in range(_MAX_SWEEPS):
        tree = cKDTree(_chord_points(theta, phi, radius, flat))
        pairs = tree.query_pairs(target, output_type="ndarray")
        if len(pairs) == 0:
            return theta, phi
        i, j = pairs[:, 0], pairs[:, 1]
        s, arc_theta, arc_phi = _pair_separation(theta, phi, i, j, radius, flat)
        close = s < target
        if not np.any(s < diameter):
            return theta, phi
        i, j, s, arc_theta, arc_phi = i[close], j[close], s[close], arc_theta[close], arc_phi[close]
        push = 0.5 * (target - s) / np.maximum(s, 1e-12)
        move_theta = np.zeros(n)
        move_phi = np.zeros(n)
        # The arc components point from i to j: move i backwards and j forwards (j's frame ~ i's here).
        np.add.at(move_theta, i, -push * arc_theta)
        np.add.at(move_theta, j, push * arc_theta)
        np.add.at(move_phi, i, -push * arc_phi)
        np.add.at(move_phi, j, push * arc_phi)
        sin_theta = 1.0 if flat else np.sin(theta)
        theta = np.clip(theta + move_theta / radius, theta_lo, theta_hi)
        phi = np.mod(phi + move_phi / (radius * sin_theta), 2 * np.pi)
    raise PlacementError(f"could not place {n} disks without overlap (area fraction {fraction:.3f}); "
                         "use fewer disks or a wider band")


def random_velocities(params: Params, theta, rng: np.random.Generator, speed: float, zero_momentum: bool):
    """(v_theta, v_phi): speed ``speed`` in uniformly random tangent directions (see the module docstring)."""
    n = theta.shape[0]
    angle = rng.uniform(0.0, 2 * np.pi, n)
    v_theta, v_phi = speed * np.cos(angle), speed * np.sin(angle)
    if zero_momentum and n > 1:
        lever = np.ones(n) if params.flat else float(params.radius) * np.sin(theta)
        omega = np.sum(lever * v_phi) / np.sum(lever**2)
        v_phi = v_phi - omega * lever
        rms = np.sqrt(np.mean(v_theta**2 + v_phi**2))
        if rms > 0:
            v_theta, v_phi = v_theta * speed / rms, v_phi * speed / rms
    return v_theta, v_phi


def random_state(params: Params, n: int, *, seed: int = 0, speed: float = 1.0, zero_momentum: bool = False,
                 diameter: float = 1.0, dtype=None, max_area_fraction: float = MAX_AREA_FRACTION) -> State:
    """A reproducible random State of ``n`` disks for ``params`` (see the module docstring).

    ``max_area_fraction`` above the default is for forced runs (``--force``): placement may then fail.
    """
    rng = np.random.default_rng(seed)
    theta, phi = place_disks(params, n, rng, diameter, max_area_fraction)
    v_theta, v_phi = random_velocities(params, theta, rng, speed, zero_momentum)
    dtype = dtype or jnp.zeros(()).dtype
    return make_state(theta, phi, v_theta, v_phi, diameter=np.full(n, diameter), dtype=dtype)


def pad_state(state: State, n_total: int) -> State:
    """Pad to ``n_total`` slots with inactive, motionless disks parked on the equator (masked everywhere)."""
    extra = n_total - state.n
    if extra < 0:
        raise ValueError(f"cannot pad {state.n} disks down to {n_total}")

    def pad(x, value):
        return jnp.concatenate([x, jnp.full((extra,), value, x.dtype)])

    return State(pad(state.theta, np.pi / 2), pad(state.phi, 0.0), pad(state.v_theta, 0.0), pad(state.v_phi, 0.0),
                 pad(state.active, False), pad(state.diameter, 1.0), pad(state.mass, 1.0))
