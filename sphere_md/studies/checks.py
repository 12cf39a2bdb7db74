"""The paper's own three checks (physics.md section 5), each as data (an xarray Dataset) and a verdict.

1. fall:     disks that never meet, released at rest, fall to the bottom parallel and come to rest there.
2. head_on:  two disks moving head-on along the equator (gravity off): each rebounds with e = exp(-beta t_c)
             times its speed, stays on the equator, and meets the other again after about 2 pi R: the KE
             falls by e^2 at every meeting, i.e. to zero.
3. flat:     on the flat strip (R -> infinity) the KE tends to zero when the initial momentum along the strip
             is zero (it is conserved there; otherwise KE -> P_x^2 / (2 M)).
"""

from __future__ import annotations

import math

import numpy as np
import xarray as xr

from sphere_md.initial import random_state
from sphere_md.io import to_xarray
from sphere_md.params import Params, pair_restitution, theta_bounds, wall_damping
from sphere_md.simulation import simulate
from sphere_md.state import make_state


def resting_theta(params: Params, diameter: float = 1.0) -> float:
    """Polar angle where a disk rests on the bottom parallel: K_n delta = m g sin(theta),
    delta = d/2 - R (theta_b - theta).

    Solved by fixed-point iteration (the overlap is ~ g / K_n, so two iterations are exact to round-off).
    """
    _, theta_bot = (float(x) for x in theta_bounds(params))
    radius, k_n, g = float(params.radius), float(params.k_n), float(params.gravity)
    theta = theta_bot - 0.5 * diameter / radius
    for _ in range(50):
        overlap = g * math.sin(theta) / k_n
        theta = theta_bot - (0.5 * diameter - overlap) / radius
    return theta


def check_fall(params: Params | None = None, n: int = 8, duration: float = 120.0, dt: float = 1e-3) -> xr.Dataset:
    """Check 1: ``n`` disks far apart in longitude, released at rest; KE and the distance to the resting angle."""
    params = params or Params()
    phi = np.linspace(0, 2 * np.pi, n, endpoint=False)
    rng = np.random.default_rng(1)
    theta_top, theta_bot = (float(x) for x in theta_bounds(params))
    margin = 0.5 / float(params.radius)
    theta = rng.uniform(theta_top + margin, theta_bot - margin, n)
    state = make_state(theta, phi, np.zeros(n), np.zeros(n))
    steps = int(round(duration / dt / 100)) * 100
    result = simulate(params, state, steps=steps, dt=dt, record_every=100)
    ds = to_xarray(result, {"check": "fall"})
    rest = resting_theta(params)
    offset = np.abs(np.asarray(result.final_state.theta) - rest)
    ds.attrs.update(final_kinetic_energy=float(result.series["kinetic_energy"][-1]),
                    max_theta_offset_d=float(offset.max() * float(params.radius)), resting_theta=rest,
                    wall_damping=float(wall_damping(params)))
    return ds


def check_head_on(params: Params | None = None, radius: float = 3.0, speed: float = 1.0, dt: float = 2e-4,
                  meetings: int = 2) -> xr.Dataset:
    """Check 2: head-on pair on the equator, gravity off, until ``meetings`` collisions have happened."""
    params = (params or Params()).replace(radius=radius, gravity=0.0)
    e = float(pair_restitution(params))
    gap = 0.2
    half_angle = (1.0 + gap) / (2 * radius)
    state = make_state(np.full(2, np.pi / 2), np.array([-half_angle, half_angle]), np.zeros(2),
                       np.array([speed, -speed]))
    # First meeting after gap / (2 v); the next after (2 pi R - d) / (2 e v): cover `meetings` of them.
    duration = gap / (2 * speed) + sum((2 * np.pi * radius - 1.0) / (2 * speed * e**k) for k in range(1, meetings)) + 0.3
    steps = int(math.ceil(duration / dt / 50)) * 50
    result = simulate(params, state, steps=steps, dt=dt, record_every=50, trajectory=True)
    ds = to_xarray(result, {"check": "head_on"})
    ke = result.series["kinetic_energy"]
    contacts = result.series["n_contacts"] > 0
    ends = np.flatnonzero(contacts[:-1] & ~contacts[1:]) + 1
    after = [float(ke[i + 1]) for i in ends if i + 1 < ke.size]
    theta_dev = float(np.max(np.abs(result.series["trajectory_theta"] - np.pi / 2)))
    ds.attrs.update(analytic_restitution=e, kinetic_energy_initial=float(ke[0]),
                    kinetic_energy_after_meetings=after if after else "none",
                    speed_ratio_first=float(np.sqrt(after[0] / ke[0])) if after else "none",
                    max_theta_deviation=theta_dev, meetings=len(after))
    return ds


def check_flat(params: Params | None = None, n: int = 100, duration: float = 40.0, dt: float = 1e-3,
               seed: int = 0) -> xr.Dataset:
    """Check 3: the flat strip of the same width, with and without zero initial momentum along the strip."""
    params = (params or Params()).replace(flat=True)
    members = []
    for zero in (True, False):
        state = random_state(params, n, seed=seed, zero_momentum=zero)
        steps = int(round(duration / dt / 100)) * 100
        result = simulate(params, state, steps=steps, dt=dt, record_every=100)
        ds = to_xarray(result)
        members.append(ds[["kinetic_energy", "kinetic_energy_rotation", "angular_momentum_z", "total_energy",
                           "dissipated_energy"]])
    out = xr.concat(members, dim=xr.DataArray([1, 0], dims="zero_momentum", name="zero_momentum"))
    out.attrs.update(params=str(params), n=n, check="flat")
    return out
