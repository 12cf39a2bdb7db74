"""The paper's own three checks (physics.md section 5), each as data (an xarray Dataset) and a verdict.

1. fall:     disks that never meet, released at rest, fall to the bottom parallel and come to rest there.
2. head_on:  two disks moving head-on along the equator (gravity off): each rebounds with e = exp(-beta t_c)
             times its speed, stays on the equator, and meets the other again after about 2 pi R: the KE
             falls by e^2 at every meeting, i.e. to zero.
3. flat:     on the flat strip (R -> infinity) the KE tends to zero when the initial momentum along the strip
             is zero (it is conserved there; otherwise KE -> P_x^2 / (2 M)).
And the flat limit itself (issue 2, check 3(c)), :func:`check_flat_limit`: one disk bouncing in bands of the
same width on spheres of growing R follows the strip's trajectory ever more closely.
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


def resting_theta(params: Params, diameter: float = 1.0, angular_momentum=0.0):
    """Polar angle where a disk rests on the bottom parallel [rad].

    Balance along e_theta of the wall spring, gravity and the connection term of a disk that circulates
    along the parallel with L_z = m R sin(theta) w (physics.md section 3, du/dt = w^2 cot(theta) / R + F/m):
    K_n delta = m g sin(theta) + m w^2 cot(theta) / R, delta = d/2 - R (theta_b - theta), m = 1.
    ``angular_momentum`` may be an array (one resting angle per disk).  Solved by fixed-point iteration
    (the overlap is ~ g / K_n, so a few iterations are exact to round-off).
    """
    _, theta_bot = (float(x) for x in theta_bounds(params))
    radius, k_n, g = float(params.radius), float(params.k_n), float(params.gravity)
    lz = np.asarray(angular_momentum, dtype=float)
    theta = np.full(lz.shape, theta_bot - 0.5 * diameter / radius)
    for _ in range(50):
        w = lz / (radius * np.sin(theta))
        overlap = (g * np.sin(theta) + w**2 / (radius * np.tan(theta))) / k_n
        theta = theta_bot - (0.5 * diameter - overlap) / radius
    return float(theta) if theta.ndim == 0 else theta


def check_fall(params: Params | None = None, n: int = 8, duration: float = 120.0, dt: float = 1e-3,
               speed_phi: float = 0.0) -> xr.Dataset:
    """Check 1: ``n`` disks far apart in longitude, released at rest; KE and the distance to the resting angle.

    With ``speed_phi`` the disks start from one latitude with that speed along the parallel (v_phi): the meridional
    motion must die out on the (frictionless) bottom parallel while L_z is conserved, and each disk comes to
    rest in theta where the wall spring balances gravity and the connection term (:func:`resting_theta`).
    Attributes: final_kinetic_energy, final_meridional_kinetic_energy (sum v_theta^2 / 2 at the end),
    max_theta_offset_d (max_i R |theta_i - resting theta_i| [d]), angular_momentum_z_initial,
    max_angular_momentum_z_change (max_t |L_z(t) - L_z(0)| / max(|L_z(0)|, 1)).
    """
    params = params or Params()
    phi = np.linspace(0, 2 * np.pi, n, endpoint=False)
    rng = np.random.default_rng(1)
    theta_top, theta_bot = (float(x) for x in theta_bounds(params))
    margin = 0.5 / float(params.radius)
    theta = rng.uniform(theta_top + margin, theta_bot - margin, n)
    if speed_phi:
        # Disks released at different latitudes along the parallel would circulate at different angular
        # speeds and meet; from one latitude they keep equal angular speeds and never do.
        theta = np.full(n, theta[0])
    state = make_state(theta, phi, np.zeros(n), np.full(n, float(speed_phi)))
    steps = int(round(duration / dt / 100)) * 100
    result = simulate(params, state, steps=steps, dt=dt, record_every=100)
    ds = to_xarray(result, {"check": "fall"})
    final = result.final_state
    lz_disk = float(params.radius) * np.sin(theta) * float(speed_phi)  # per disk, conserved (m = 1)
    rest = resting_theta(params, angular_momentum=lz_disk)
    offset = np.abs(np.asarray(final.theta) - rest)
    lz = result.series["angular_momentum_z"]
    ds.attrs.update(final_kinetic_energy=float(result.series["kinetic_energy"][-1]),
                    final_meridional_kinetic_energy=float(0.5 * np.sum(np.asarray(final.v_theta) ** 2)),
                    max_theta_offset_d=float(offset.max() * float(params.radius)),
                    resting_theta=float(np.mean(rest)), speed_phi=float(speed_phi),
                    angular_momentum_z_initial=float(lz[0]),
                    max_angular_momentum_z_change=float(np.max(np.abs(lz - lz[0])) / max(abs(float(lz[0])), 1.0)),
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
    lz = result.series["angular_momentum_z"]
    ds.attrs.update(analytic_restitution=e, kinetic_energy_initial=float(ke[0]),
                    kinetic_energy_after_meetings=after if after else "none",
                    speed_ratio_first=float(np.sqrt(after[0] / ke[0])) if after else "none",
                    max_theta_deviation=theta_dev, meetings=len(after),
                    # L_z(0) = 0 here (equal and opposite speeds): its change is measured against sum m R |v|
                    max_angular_momentum_z_change=float(np.max(np.abs(lz - lz[0])) / (2 * radius * speed)))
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


def _strip_chart(theta, phi, radius):
    """Arc-length chart of the band: x = R phi (along the band), y = R (pi/2 - theta) (across it) [d]."""
    return radius * np.asarray(phi), radius * (np.pi / 2 - np.asarray(theta))


def check_flat_limit(radii=(20.0, 80.0, 320.0), band_width: float = 10.0, duration: float = 20.0, dt: float = 1e-3,
                     angle_deg: float = 30.0, speed: float = 1.0, params: Params | None = None,
                     record_every: int = 10) -> xr.Dataset:
    """The R -> infinity limit: one disk launched from the equator at ``angle_deg`` to the parallel, gravity on.

    For every R the band has the same width (latitude = band_width / (2 R) radians) and the same disk is run
    on the sphere and on the flat strip (``flat=True``, same width).  The error is the largest distance
    between the two arc-length trajectories (x, y) = (R phi, R (pi/2 - theta)) over the run [d] (the along-band
    difference taken modulo the period 2 pi R).  The geometric differences (metric factor cos(latitude),
    the tilt of gravity, the curvature of a great circle in this chart) are O((w / R)^2), so the error should
    fall like 1/R^2, and at least like 1/R.  Returns a Dataset with ``error`` over ``radius`` and the
    least-squares ``slope`` of log(error) vs log(R) as an attribute.
    """
    base = params or Params()
    errors, impacts = [], []
    angle = math.radians(angle_deg)
    steps = int(round(duration / dt / record_every)) * record_every
    for radius in radii:
        p = base.replace(radius=float(radius), latitude=band_width / (2.0 * float(radius)))
        runs = []
        for flat in (False, True):
            # v_theta = -speed sin(angle): northwards (y grows); v_phi = speed cos(angle) along the band
            state = make_state(np.array([np.pi / 2]), np.array([0.0]), np.array([-speed * math.sin(angle)]),
                               np.array([speed * math.cos(angle)]))
            result = simulate(p.replace(flat=flat), state, steps=steps, dt=dt, record_every=record_every,
                              trajectory=True)
            if result.status != "complete":
                raise RuntimeError(f"flat-limit run R = {radius:g}, flat = {flat}: {result.status}")
            runs.append(_strip_chart(result.series["trajectory_theta"][:, 0], result.series["trajectory_phi"][:, 0],
                                     float(radius)))
            if flat:
                impacts.append(float(result.series["dissipated_energy"][-1]))
        (xs, ys), (xf, yf) = runs
        period = 2 * np.pi * float(radius)
        dx = xs - xf
        dx -= period * np.round(dx / period)
        errors.append(float(np.max(np.hypot(dx, ys - yf))))
    errors = np.asarray(errors)
    slope = float(np.polyfit(np.log(np.asarray(radii, float)), np.log(errors), 1)[0])
    ds = xr.Dataset({"error": ("radius", errors), "strip_dissipated_energy": ("radius", np.asarray(impacts))},
                    coords={"radius": np.asarray(radii, float)})
    ds.error.attrs.update(units="d", long_name="max distance between the sphere's and the strip's arc-length "
                                               "trajectories")
    ds.attrs.update(check="flat_limit", slope=slope, band_width=band_width, duration=duration, dt=dt,
                    angle_deg=angle_deg, speed=speed)
    return ds
