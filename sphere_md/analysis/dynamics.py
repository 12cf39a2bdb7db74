"""Observables that need the velocities or the contacts: granular temperature, coordination, contact stress."""

from __future__ import annotations

import numpy as np
import xarray as xr

from sphere_md.analysis.geometry import _Active, _bucketed, _contact_pair_terms, _da, _pairs, _particle
from sphere_md.params import Params, band_area, band_width
from sphere_md.state import State


def granular_temperature(state: State, params: Params, *, n_bins: int | None = None, bin_width: float = 2.0) -> xr.Dataset:
    """Granular temperature: kinetic energy per disk of the motion relative to the local mean flow.

        T_g = (1 / N) sum_i m_i [(v_theta,i - U_b(i))^2 + (v_phi,i - Omega_b(i) rho_i)^2] / 2     [m g d]

    The local mean flow V is defined per latitude bin b (``n_bins`` equal bins in theta between the two
    parallels; default: bins about ``bin_width`` d wide).  In each bin it is a rigid rotation about z plus a
    uniform meridional flow:
      Omega_b = sum_b m rho v_phi / sum_b m rho^2   (the bin's L_z over its moment of inertia, rho = R sin theta)
      U_b     = sum_b m v_theta / sum_b m           (mass-weighted mean meridional velocity)
    Averaging (v_theta, v_phi) components across longitudes is averaging velocities carried to one another by
    rotations about z (the band's symmetry), so no parallel-transport ambiguity arises.  A rigid rotation
    of the whole assembly, or any differential rotation that is rigid within each bin, has T_g = 0.  On the
    strip rho = 1 (as in :mod:`sphere_md.observables`), so Omega_b rho is the bin's mean drift v_x.
    T_g is the fluctuation KE per disk (2 degrees of freedom): the temperature per degree of freedom is T_g / 2.
    No small-sample correction is applied (each bin's mean removes 2 of its 2 n_b degrees of freedom).

    Returns a Dataset: ``granular_temperature`` (scalar), per bin ``bin_count``, ``bin_mean_v_theta`` (U_b),
    ``bin_angular_velocity`` (Omega_b), ``bin_temperature``; per disk ``dv_theta``, ``dv_phi`` (fluctuations).
    """
    a = _Active(state, params)
    width = float(band_width(params))
    if n_bins is None:
        n_bins = max(1, int(round(width / bin_width)))
    edges = np.linspace(a.theta_top, a.theta_bot, n_bins + 1)
    b = np.clip(np.searchsorted(edges, a.theta, side="right") - 1, 0, n_bins - 1)
    rho = a.surface.axis_lever(a.theta)
    m = a.mass
    mass_b = np.bincount(b, m, n_bins)
    inertia_b = np.bincount(b, m * rho**2, n_bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        omega_b = np.bincount(b, m * rho * a.v_phi, n_bins) / inertia_b
        u_b = np.bincount(b, m * a.v_theta, n_bins) / mass_b
    dv_theta = a.v_theta - u_b[b]
    dv_phi = a.v_phi - omega_b[b] * rho
    ke = 0.5 * m * (dv_theta**2 + dv_phi**2)
    count_b = np.bincount(b, minlength=n_bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        temp_b = np.bincount(b, ke, n_bins) / count_b
    centres = 0.5 * (edges[1:] + edges[:-1])
    coords = {"bin_theta": ("bin", centres, {"units": "rad", "long_name": "polar angle of the bin centre"})}
    ds = xr.Dataset(
        {
            "granular_temperature": _da(np.sum(ke) / a.n if a.n else np.nan, (), "m g d",
                                        "KE per disk relative to the local mean flow (per-bin rotation about z "
                                        "+ meridional mean)"),
            "bin_count": _da(count_b, ("bin",), "1", "active disks in the latitude bin"),
            "bin_mean_v_theta": _da(u_b, ("bin",), "sqrt(g d)", "mass-weighted mean v_theta of the bin (U_b)"),
            "bin_angular_velocity": _da(omega_b, ("bin",), a.surface.angular_velocity_units,
                                        "L_z / I_z of the bin (Omega_b; strip: mean v_x)"),
            "bin_temperature": _da(temp_b, ("bin",), "m g d", "fluctuation KE per disk in the bin"),
            "dv_theta": _particle(a, dv_theta, "sqrt(g d)", "v_theta minus the local mean flow"),
            "dv_phi": _particle(a, dv_phi, "sqrt(g d)", "v_phi minus the local mean flow"),
        },
        coords=coords,
    )
    ds.attrs.update(n_bins=n_bins, definition="T_g = (1/N) sum m |v - V_local|^2 / 2")
    return ds


def _contacts(a: _Active):
    """Touching pairs (overlap (d_i + d_j)/2 - s > 0, the force law's criterion)."""
    dmax = float(a.diameter.max()) if a.n else 1.0
    i, j, s, t_ij, t_ji, b = _pairs(a, dmax)
    touching = s < 0.5 * (a.diameter[i] + a.diameter[j])
    return i[touching], j[touching], s[touching], t_ij[touching], t_ji[touching], b[touching]


def coordination(state: State, params: Params) -> xr.Dataset:
    """Contact numbers: per disk z_i = #{j active : s_ij < (d_i + d_j) / 2}, and Z = 2 N_c / N.

    Contacts are those the force law acts on (positive overlap), s_ij the geodesic distance.  Wall contacts
    (centre closer than d_i / 2 to a parallel at rest) are counted separately in ``wall_contacts`` and are not in
    z_i or Z.  Rattlers are not removed.  Returns a Dataset: ``coordination`` (particle), ``wall_contacts``
    (particle), ``mean_coordination`` Z, ``n_contacts`` N_c, ``n_active`` N.
    """
    a = _Active(state, params)
    i, j, *_ = _contacts(a)
    z = np.bincount(i, minlength=a.n) + np.bincount(j, minlength=a.n)
    walls = (a.gap_top < 0.5 * a.diameter).astype(int) + (a.gap_bottom < 0.5 * a.diameter).astype(int)
    return xr.Dataset({
        "coordination": _particle(a, z, "1", "disk-disk contacts of each disk", fill=0),
        "wall_contacts": _particle(a, walls, "1", "walls (parallels) each disk touches", fill=0),
        "mean_coordination": _da(2.0 * i.size / a.n if a.n else np.nan, (), "1",
                                 "mean disk-disk contacts per active disk, 2 N_c / N"),
        "n_contacts": _da(i.size, (), "1", "number of disk-disk contacts N_c"),
        "n_active": _da(a.n, (), "1", "number of active disks N"),
    })


def contact_stress(state: State, params: Params, *, area: float | None = None) -> xr.Dataset:
    """Contact (Love-Weber) stress tensor of the band, compression positive, in local tangent frames.

        sigma_ab = (1 / A) sum_{contacts i<j} f_a l_b,    a, b in {theta, phi}          [m g / d]

    f is the force of disk i on disk j and l = s_ij t the branch vector from i to j (length the geodesic
    distance), both taken at the contact's geodesic midpoint m = (n_i + n_j) / |n_i + n_j| and written on the
    frame (e_theta, e_phi) at m: there t = (n_j - n_i) / |n_j - n_i| and, with the law's normal force F_n
    (repulsive > 0) and shear force F_s b on i (:func:`sphere_md.laws.contact_pair_terms`, its b the
    great-circle normal, the same at i, m and j), f = F_n t - F_s b.  Summing components across contacts is
    meaningful because rotations about z (the band's symmetry) carry one such frame to another; the tensor is
    not symmetric when shear forces act (no disk spin balances their torque).  On the strip the frame is
    (e_theta, e_phi) = (-y, x) everywhere.  A is the band's area (``area`` overrides).  The force law is the
    simulation's (velocities enter through the dashpot and the shear); walls and gravity are external, not in it.

    Returns a Dataset: ``stress`` (row, col), ``pressure`` = (sigma_tt + sigma_pp) / 2, ``n_contacts``.
    """
    a = _Active(state, params)
    i, j, s, t_ij, _, b = _contacts(a)
    area = float(band_area(params)) if area is None else float(area)
    sigma = np.zeros((2, 2))
    if i.size:
        force_i = _bucketed(lambda *x: _contact_pair_terms(*x, params)[0], a.pos[i], a.pos[j], a.vel[i], a.vel[j],
                            a.diameter[i], a.diameter[j], a.mass[i], a.mass[j], np.ones(i.shape, bool))
        normal = -np.sum(force_i * t_ij, -1)
        shear = np.sum(force_i * b, -1)
        t_mid, e_theta, e_phi = a.surface.host_contact_frame(a.pos[i], a.pos[j], t_ij, a.frame_at)
        f = normal[:, None] * t_mid - shear[:, None] * b
        l_vec = s[:, None] * t_mid
        basis = np.stack([e_theta, e_phi], axis=1)  # (contacts, 2, 3)
        f_ab = np.einsum("cax,cx->ca", basis, f)
        l_ab = np.einsum("cax,cx->ca", basis, l_vec)
        sigma = np.einsum("ca,cb->ab", f_ab, l_ab) / area
    comp = ["theta", "phi"]
    return xr.Dataset({
        "stress": _da(sigma, ("row", "col"), "m g / d", "contact stress (1/A) sum f (x) l, compression positive",
                      coords={"row": comp, "col": comp}),
        "pressure": _da(0.5 * np.trace(sigma), (), "m g / d", "(sigma_theta_theta + sigma_phi_phi) / 2"),
        "n_contacts": _da(int(i.size), (), "1", "disk-disk contacts"),
    }, attrs={"area": area, "frame": "(e_theta, e_phi) at each contact's geodesic midpoint"})
