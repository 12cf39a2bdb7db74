"""Random initial states: N non-overlapping disks, uniform by area in the band, random velocity directions.

Placement (numpy, host side: it runs once per run, not in the hot loop):
  1. centres drawn uniformly by area in the part of the band a centre may occupy (z = cos(theta) uniform
     and phi uniform on the sphere; x, y uniform on the strip), |theta - pi/2| <= L - d / (2 R);
  2. overlaps removed by minimising the soft-core energy sum (d' - s_ij)^2 / 2 over the pairs closer than
     d' = d (1 + 1e-3) (s_ij the geodesic distance) with FIRE (Bitzek et al., PRL 97, 170201 (2006)), the
     centres kept inside the band (clipped to it, outward velocity removed), until every geodesic distance
     is at least the contact distance d.  Candidate pairs come from a k-d tree on 3D chord positions
     (chord <= arc, so no overlapping pair is missed), kept as a Verlet list with a skin of 0.3 d.
This is a uniform random draw followed by a soft-core relaxation (the large-scale uniformity of the draw is
kept); it reaches area fractions up to MAX_AREA_FRACTION (0.82) in seconds for N = 10^4 (6 s of CPU time at
0.8 on the sphere, 3 s on the strip, measured in docs/results/core.md; the earlier pairwise-separation sweeps
needed about 2 minutes there).  The area fraction is N pi d^2 / 4 over the band's area.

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
_MAX_ITERATIONS = 20000
_SKIN = 0.3  # Verlet-list skin of the relaxation [d]


class PlacementError(ValueError):
    """The disks cannot be placed (too many for the band, or the relaxation did not converge)."""


def area_fraction(params: Params, n: int, diameter: float = 1.0) -> float:
    """N pi d^2 / 4 divided by the band's area (spherical zone, or strip 2 pi R x 2 R L)."""
    radius, lat = float(params.radius), float(params.latitude)
    area = 2 * math.pi * radius * 2 * radius * lat if params.flat else 4 * math.pi * radius**2 * math.sin(lat)
    return n * math.pi * diameter**2 / 4 / area


class _SphereBand:
    """Unit normals n (N, 3) of centres in the band |theta - pi/2| <= half; arc lengths in d."""

    def __init__(self, radius, half):
        self.radius = radius
        self.z_lo, self.z_hi = math.cos(np.pi / 2 + half), math.cos(np.pi / 2 - half)

    def points(self, theta, phi):
        return np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], -1)

    def chart(self, x):
        return np.arctan2(np.hypot(x[:, 0], x[:, 1]), x[:, 2]), np.mod(np.arctan2(x[:, 1], x[:, 0]), 2 * np.pi)

    def chord_points(self, x):
        return self.radius * x

    def pairs(self, x, i, j):
        """Geodesic distance s and unit tangents t_ij (at i, to j), t_ji (at j, to i) of the pairs."""
        cross = np.cross(x[i], x[j])
        sin_a = np.sqrt(np.sum(cross * cross, -1))
        s = self.radius * np.arctan2(sin_a, np.sum(x[i] * x[j], -1))
        b = cross / np.maximum(sin_a, 1e-300)[:, None]
        return s, np.cross(b, x[i]), np.cross(x[j], b)

    def move(self, x, v, dt):
        """x += v dt along the tangent plane (renormalised), clipped into the band; v kept tangent."""
        x = x + (dt / self.radius) * v
        x /= np.linalg.norm(x, axis=-1, keepdims=True)
        z = np.clip(x[:, 2], self.z_lo, self.z_hi)
        out = z != x[:, 2]
        if np.any(out):
            scale = np.sqrt(np.maximum(1 - z[out] ** 2, 0.0)) / np.hypot(x[out, 0], x[out, 1])
            x[out, 0] *= scale
            x[out, 1] *= scale
            x[out, 2] = z[out]
            v[out] -= np.sum(v[out] * _meridian(x[out]), -1, keepdims=True) * _meridian(x[out])
        v -= np.sum(v * x, -1, keepdims=True) * x
        return x, v

    def displacement(self, x, ref):
        return self.radius * np.linalg.norm(x - ref, axis=-1)


def _meridian(x):
    """Unit e_theta at unit normals x (away from the poles)."""
    rho = np.hypot(x[:, 0], x[:, 1])
    return np.stack([x[:, 2] * x[:, 0] / rho, x[:, 2] * x[:, 1] / rho, -rho], -1)


class _StripBand:
    """Points (x, y) of the strip, x periodic with period 2 pi R, |y| <= R half; lengths in d."""

    def __init__(self, radius, half):
        self.radius = radius
        self.period = 2 * np.pi * radius
        self.y_max = radius * half

    def points(self, theta, phi):
        return np.stack([self.radius * phi, self.radius * (np.pi / 2 - theta)], -1)

    def chart(self, x):
        return np.pi / 2 - x[:, 1] / self.radius, np.mod(x[:, 0] / self.radius, 2 * np.pi)

    def chord_points(self, x):
        # The strip wrapped on a cylinder of radius R: chord <= arc along x, exact across.
        angle = x[:, 0] / self.radius
        return np.stack([self.radius * np.cos(angle), self.radius * np.sin(angle), x[:, 1]], -1)

    def pairs(self, x, i, j):
        delta = x[j] - x[i]
        delta[:, 0] -= self.period * np.round(delta[:, 0] / self.period)
        s = np.hypot(delta[:, 0], delta[:, 1])
        t = delta / np.maximum(s, 1e-300)[:, None]
        return s, t, -t

    def move(self, x, v, dt):
        x = x + dt * v
        x[:, 0] = np.mod(x[:, 0], self.period)
        out = np.abs(x[:, 1]) > self.y_max
        if np.any(out):
            x[out, 1] = np.clip(x[out, 1], -self.y_max, self.y_max)
            v[out, 1] = 0.0
        return x, v

    def displacement(self, x, ref):
        delta = x - ref
        delta[:, 0] -= self.period * np.round(delta[:, 0] / self.period)
        return np.hypot(delta[:, 0], delta[:, 1])


def _relax(band, x, diameter, max_iterations=_MAX_ITERATIONS):
    """FIRE minimisation of the soft-core overlap energy; returns x with every pair at least ``diameter`` apart.

    Returns None if it has not converged after ``max_iterations`` steps.  Unit masses and stiffness; the FIRE
    constants are the paper's (N_min 5, f_inc 1.1, f_dec 0.5, alpha 0.1, f_alpha 0.99), dt_max 0.5.
    """
    n = x.shape[0]
    target = diameter * (1 + 1e-3)  # push to a hair beyond contact, accept at contact
    skin = _SKIN * diameter
    v = np.zeros_like(x)
    dt, dt_max, alpha, n_positive = 0.1, 0.5, 0.1, 0
    ref = None
    for _ in range(max_iterations):
        if ref is None or np.max(band.displacement(x, ref)) > 0.5 * skin:
            pairs = cKDTree(band.chord_points(x)).query_pairs(target + skin, output_type="ndarray")
            i, j = pairs[:, 0], pairs[:, 1]
            ref = x.copy()
        s, t_ij, t_ji = band.pairs(x, i, j)
        if not np.any(s < diameter):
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
    band = _StripBand(radius, half) if flat else _SphereBand(radius, half)
    x = _relax(band, band.points(theta, phi), diameter)
    if x is None:
        raise PlacementError(f"could not place {n} disks without overlap (area fraction {fraction:.3f}); "
                             "use fewer disks or a wider band")
    theta, phi = band.chart(x)
    return np.clip(theta, theta_lo, theta_hi), phi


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
