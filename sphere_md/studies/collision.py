"""Fig. 4 of the paper made quantitative: a head-on collision along the equator with unequal speeds, gravity off.

Disk 0 starts at phi = -a moving east (v_phi = +v0), disk 1 at phi = +a moving west (v_phi = -v1), both on the
equator, surfaces about 0.2 d apart.  On the equator the motion is one-dimensional (along the great circle), so the
correct model gives, with the 1D velocities u0 = v0, u1 = -v1, M = m0 + m1, V = (m0 u0 + m1 u1) / M,
mu = m0 m1 / M:  KE_after = KE_cm + e^2 KE_rel,  KE_cm = M V^2 / 2,  KE_rel = mu (u0 - u1)^2 / 2, with
e = pair_restitution(params) = exp(-beta t_c) (unclamped law).  Both disks stay on the equator, the 3D angular
momentum L = R sum m n x v is conserved (only L_z is non-zero), and the flat strip (x = R phi, y = 0) gives the
same numbers: on the equator the sphere's dynamics is the strip's 1D dynamics.

Time-step error (measured; physics.md section 2): with the unclamped dashpot the force jumps at both ends of the
contact, and the scheme sees the contact for N whole steps, N = the number of force evaluations with overlap.  The
first-order error of the rebound is that of a contact lasting N dt instead of t_c:
    relative_ratio - e^2 ~= -4 beta e^2 (N dt - t_c)      (beta = gamma_n, m_eff = m / 2)
(the jump in relative acceleration at the end is 2 beta v_out, at the start 2 beta v_in, which the linear contact
scales by e on the way out: both ends count the same).  Only N, not where in a step the contact starts, matters,
so |error| <= 2 beta e^2 dt (first order, but a sawtooth in t_c / dt: at dt = 1e-4 and 5e-5 with the paper's
numbers |t_c - N dt| is 0.23e-4 either way, so the plain error barely changes between them).  The gap is set so
that the contact starts at ``start_phase`` of a step (mid-step by default): then N = floor(start_phase + t_c / dt)
is well defined.  ``ratio_error_corrected`` subtracts the first-order prediction; what remains is second order
(for the correct model), or the model's own error (an ablation, a clamped normal force: the prediction is the
unclamped law's, the clamped law's end has no jump).
Computations run in float64 (``jax.enable_x64`` locally).
"""

from __future__ import annotations

import math

import jax
import numpy as np
import xarray as xr

from sphere_md.params import Params, pair_contact_time, pair_restitution
from sphere_md.simulation import simulate
from sphere_md.state import make_state
from sphere_md.surfaces import Sphere

NOMINAL_GAP = 0.2   # [d] surface gap at t = 0 (rounded up so the contact starts at start_phase of a step)
TAIL_STEPS = 20     # free-flight steps kept after the contact has ended


def _angular_momentum(theta, phi, v_theta, v_phi, mass, radius, flat):
    """L = R sum m n x v (sphere, 3-vector); on the strip [0, 0, R P_x] (its analogue, documented)."""
    if flat:
        return np.array([0.0, 0.0, radius * float(np.sum(mass * v_phi))])
    n, v = (np.asarray(x) for x in Sphere(radius).embed(theta, phi, v_theta, v_phi))
    return radius * np.sum(mass[:, None] * np.cross(n, v), axis=0)


def head_on_unequal(*, radius: float = 3.0, speeds=(1.5, 0.5), dt: float = 1e-4, params: Params | None = None,
                    flat: bool = False, integrator: str = "verlet", start_phase: float = 0.5) -> dict:
    """One head-on collision of unequal speeds on the equator (or the strip's centre line with ``flat``).

    ``params`` (default the paper's law) gets radius = ``radius``, gravity = 0 and flat = ``flat``.  Returns a
    dict of floats (lists for vectors, JSON-serialisable); see the module docstring for the expected values.
    ``kinetic_energy_after`` is taken in free flight, ``TAIL_STEPS`` steps after the contact has ended.
    """
    with jax.enable_x64(True):
        return _head_on(radius, speeds, dt, params, flat, integrator, start_phase)


def _head_on(radius, speeds, dt, params, flat, integrator, start_phase):
    radius, dt = float(radius), float(dt)
    v0, v1 = (float(s) for s in speeds)
    if v0 + v1 <= 0:
        raise ValueError("the disks must approach: speeds[0] + speeds[1] > 0")
    if not 0.0 < start_phase < 1.0:
        raise ValueError("start_phase must lie strictly between 0 and 1")
    params = (params or Params()).replace(radius=radius, gravity=0.0, flat=flat)
    e = float(pair_restitution(params))
    t_c = float(pair_contact_time(params))
    closing = v0 + v1
    n_free = math.floor(NOMINAL_GAP / (closing * dt))
    gap = (n_free + start_phase) * closing * dt
    t_start = gap / closing
    half_angle = (1.0 + gap) / (2.0 * radius)
    mass = np.ones(2)
    u = np.array([v0, -v1])
    state = make_state(np.full(2, np.pi / 2), np.array([-half_angle, half_angle]), np.zeros(2), u,
                       mass=mass, dtype=np.float64)
    window = 1.5 * t_c
    for _ in range(4):
        steps = int(math.ceil((t_start + window) / dt / 100.0)) * 100 + TAIL_STEPS
        # chunks of TAIL_STEPS steps divide every such run (100 k + TAIL_STEPS steps), so every dt and window
        # runs the same compiled chunk (dt is traced): one program per surface, not one per run length
        result = simulate(params, state, steps=steps, dt=dt, record_every=1, integrator=integrator,
                          trajectory=True, chunk_steps=TAIL_STEPS)
        if result.status != "complete":
            raise RuntimeError(f"head-on run stopped: {result.status}")
        touching = np.asarray(result.series["n_contacts"]) > 0
        if touching.any() and not touching[-TAIL_STEPS:].any():
            break
        window *= 3.0
    else:
        raise RuntimeError("the contact did not end (overdamped unclamped dashpot?) or never began")
    contact_steps = int(np.sum(touching))
    ke = np.asarray(result.series["kinetic_energy"])
    ke_before, ke_after = float(ke[0]), float(ke[-1])
    total = float(mass.sum())
    v_cm = float(np.dot(mass, u)) / total
    ke_cm = 0.5 * total * v_cm**2
    ke_rel = 0.5 * (mass[0] * mass[1] / total) * (u[0] - u[1]) ** 2
    ratio = (ke_after - ke_cm) / ke_rel
    beta = float(params.gamma_n)   # m gamma_n / (2 m_eff) with m_eff = m / 2
    predicted = -4.0 * beta * e**2 * (contact_steps * dt - t_c)
    s0, s1 = state, result.final_state
    l_before = _angular_momentum(*(np.asarray(x) for x in (s0.theta, s0.phi, s0.v_theta, s0.v_phi)), mass, radius, flat)
    l_after = _angular_momentum(*(np.asarray(x) for x in (s1.theta, s1.phi, s1.v_theta, s1.v_phi)), mass, radius, flat)
    theta_dev = float(np.max(np.abs(np.asarray(result.series["trajectory_theta"]) - np.pi / 2)))
    return {
        "radius": radius, "dt": dt, "flat": bool(flat), "speeds": [v0, v1], "integrator": integrator,
        "gap": float(gap), "start_phase": float(start_phase), "contact_time": t_c,
        "contact_steps": contact_steps, "restitution": e,
        "kinetic_energy_before": ke_before, "kinetic_energy_after": ke_after,
        "kinetic_energy_cm": float(ke_cm), "kinetic_energy_rel": float(ke_rel),
        "relative_ratio": float(ratio), "ratio_error": float(ratio - e**2),
        "predicted_ratio_error": float(predicted), "ratio_error_corrected": float(ratio - e**2 - predicted),
        "max_theta_deviation": theta_dev,
        "angular_momentum_before": [float(x) for x in l_before],
        "angular_momentum_after": [float(x) for x in l_after],
        "angular_momentum_change": float(np.linalg.norm(l_after - l_before) / (radius * np.sum(mass * np.abs(u)))),
        "gained_energy": ke_after - ke_before,
        "gained_vs_correct": float(ke_after - (ke_cm + e**2 * ke_rel)),
    }


_VARIABLES = {   # name: (units, long_name)
    "relative_ratio": ("1", "(KE_after - KE_cm) / KE_rel on the sphere (correct model: e^2)"),
    "ratio_error": ("1", "relative_ratio - e^2 on the sphere"),
    "ratio_error_corrected": ("1", "ratio_error less its first-order prediction -4 beta e^2 (N dt - t_c)"),
    "contact_steps": ("1", "N: steps whose force evaluation sees the overlap (sphere)"),
    "kinetic_energy_after": ("m g d", "kinetic energy in free flight after the contact (sphere)"),
    "max_theta_deviation": ("rad", "max |theta - pi/2| over the run (sphere)"),
    "angular_momentum_change": ("1", "|L_after - L_before| / (R sum m |v|) (sphere)"),
    "strip_relative_ratio": ("1", "(KE_after - KE_cm) / KE_rel on the flat strip"),
    "sphere_minus_strip": ("1", "(KE_after sphere - KE_after strip) / KE_after strip"),
}


def collision_table(*, dts=(1e-4, 5e-5), radius: float = 3.0, speeds=(1.5, 0.5), params: Params | None = None,
                    integrator: str = "verlet", start_phase: float = 0.5) -> xr.Dataset:
    """:func:`head_on_unequal` on the sphere and on the strip at each dt: a Dataset over ``dt``.

    ``converging`` (1/0): |ratio_error| at the smallest dt is below that at the largest; ``converging_corrected``
    the same for ``ratio_error_corrected``.  Attributes are numbers, strings or lists of numbers (netCDF-safe).
    """
    dts = [float(x) for x in dts]
    rows = {name: [] for name in _VARIABLES}
    sphere = None
    for dt in dts:
        kw = dict(radius=radius, speeds=speeds, dt=dt, params=params, integrator=integrator, start_phase=start_phase)
        sphere = head_on_unequal(**kw)
        strip = head_on_unequal(flat=True, **kw)
        for name in ("relative_ratio", "ratio_error", "ratio_error_corrected", "contact_steps",
                     "kinetic_energy_after", "max_theta_deviation", "angular_momentum_change"):
            rows[name].append(sphere[name])
        rows["strip_relative_ratio"].append(strip["relative_ratio"])
        rows["sphere_minus_strip"].append((sphere["kinetic_energy_after"] - strip["kinetic_energy_after"])
                                          / strip["kinetic_energy_after"])
    ds = xr.Dataset(coords={"dt": ("dt", np.array(dts), {"units": "sqrt(d/g)", "long_name": "time step"})})
    for name, (units, long_name) in _VARIABLES.items():
        ds[name] = ("dt", np.asarray(rows[name]), {"units": units, "long_name": long_name})
    fine, coarse = int(np.argmin(dts)), int(np.argmax(dts))

    def converging(name):
        return int(abs(rows[name][fine]) < abs(rows[name][coarse]))

    e = sphere["restitution"]
    ds.attrs.update(study="head_on_unequal", restitution=e, e_squared=e**2, radius=float(radius),
                    speeds=[float(s) for s in speeds], contact_time=sphere["contact_time"],
                    kinetic_energy_before=sphere["kinetic_energy_before"],
                    kinetic_energy_cm=sphere["kinetic_energy_cm"], kinetic_energy_rel=sphere["kinetic_energy_rel"],
                    converging=converging("ratio_error"), converging_corrected=converging("ratio_error_corrected"),
                    start_phase=float(start_phase), integrator=integrator,
                    params=str((params or Params()).replace(radius=float(radius), gravity=0.0)))
    return ds
