"""Standard granular observables of one State, on the sphere with geodesic distances (or on the flat strip).

Every function takes a :class:`sphere_md.state.State` and :class:`sphere_md.params.Params` and returns an
xarray object whose variables carry ``units`` and ``long_name``.  Inactive (padded) disks count nowhere: they
are dropped before anything is computed, and per-disk outputs hold NaN (or 0 for counts) in their slots.

  granular_temperature   T_g = (1 / N) sum_i m_i |v_i - V(x_i)|^2 / 2, V the local mean flow (see its docstring)
  coordination           z_i = #{j : s_ij < (d_i + d_j) / 2},  Z = 2 N_c / N  (disk-disk contacts)
  pair_correlation       g(s) = sum_i n_i(s) / sum_i rho_0 A_i(s), finite-band correction exact per disk
  bond_order             psi_6,i = (1 / n_i) sum_j exp(6 i alpha_ij), alpha_ij measured in (e_theta, e_phi) at i
  defects                Voronoi (spherical Delaunay) neighbour counts, 5- and 7-fold disks
  contact_stress         sigma_ab = (1 / A) sum_contacts f_a l_b, in the (e_theta, e_phi) frame of each contact

Distances are geodesic (:func:`sphere_md.space.pair_geometry`: s = R atan2(|n_i x n_j|, n_i . n_j); on the
strip the minimum image along the periodic band).  Units are the paper's (m = g = d = 1).

This is host-side analysis (numpy, scipy), not part of the compiled simulation: candidate pairs come from a
k-d tree on the 3D chord positions R n (the chord never exceeds the arc, so no pair within a geodesic cutoff is
missed), then the exact geodesic geometry of those pairs is evaluated with :mod:`sphere_md.space` (in the
precision JAX is configured for: float64 with x64 enabled).

The ``*_from_dataset`` helpers and :func:`analyze` take a run Dataset (``sphere_md.io.open_sphere_md``) or its
path and evaluate the observables of its final state; :func:`structure_series` evaluates the position-only
observables on every record of a run written with ``--trajectory``.
"""

from __future__ import annotations

import math
import os

import jax
import jax.numpy as jnp
import numpy as np
import xarray as xr

from sphere_md.forces import contact_pair_terms
from sphere_md.io import latitude_of_attrs, open_sphere_md, static_params_from_attrs
from sphere_md.params import LEAF_NAMES, Params, band_area, band_width, theta_bounds
from sphere_md.state import State, make_state

__all__ = [
    "analyze", "bond_order", "contact_stress", "coordination", "defects", "granular_temperature",
    "pair_correlation", "params_from_dataset", "state_from_dataset", "structure_series",
]

# --- shared geometry ----------------------------------------------------------------------------------------

# one program per surface type and bucket size: the surface is a pytree argument (its radius a traced leaf)
_pair_geometry = jax.jit(lambda surface, pos_i, pos_j: surface.pair_geometry(pos_i, pos_j))
_embed = jax.jit(lambda surface, theta, phi, v_theta, v_phi: surface.embed(theta, phi, v_theta, v_phi))
_frame = jax.jit(lambda surface, pos: surface.frame(pos))
_contact_pair_terms = jax.jit(contact_pair_terms)


def _bucketed(fn, *arrays, **static):
    """fn(*arrays) on arrays padded along axis 0 to a bucket size (rows repeated), outputs cut back.

    One compilation serves every size in a bucket; the padding rows are copies of real rows, so they are
    finite and are dropped from every output.
    """
    n = arrays[0].shape[0]
    size = 4096  # buckets 4096 * 8^k: few compilations (each ~0.3 s), the padding costs microseconds
    while size < n:
        size *= 8
    padded = [np.concatenate([x, np.repeat(x[-1:], size - n, axis=0)]) if n else np.zeros((size,) + x.shape[1:], x.dtype)
              for x in (np.asarray(x) for x in arrays)]
    out = fn(*(jnp.asarray(x) for x in padded), **static)
    return jax.tree_util.tree_map(lambda y: np.asarray(y)[:n], out)


class _Active:
    """The active disks of a State as float64 numpy arrays, their embedding, and their slots in the State."""

    def __init__(self, state: State, params: Params):
        active = np.asarray(state.active, bool).reshape(-1)
        self.n_slots = active.shape[0]
        self.index = np.flatnonzero(active)
        pick = lambda x: np.asarray(x, np.float64).reshape(-1)[self.index]  # noqa: E731
        self.theta, self.phi = pick(state.theta), pick(state.phi)
        self.v_theta, self.v_phi = pick(state.v_theta), pick(state.v_phi)
        self.diameter, self.mass = pick(state.diameter), pick(state.mass)
        self.n = self.index.size
        self.radius = float(params.radius)
        self.surface = type(params.surface)(self.radius)
        self.pos, self.vel = _bucketed(lambda t, p, u, w: _embed(self.surface, t, p, u, w),
                                       self.theta, self.phi, self.v_theta, self.v_phi)
        # the band between the parallels (a closed surface: pole to pole)
        theta_top, theta_bot = (float(x) for x in theta_bounds(params)) if self.surface.walls else (0.0, math.pi)
        self.theta_top, self.theta_bot = theta_top, theta_bot
        # Distance of each centre from the top and bottom parallels, along the meridian [d] (infinite on a
        # surface without walls: no disk is in a wall layer)
        walls = self.surface.walls
        self.gap_top = self.radius * (self.theta - theta_top) if walls else np.full(self.n, np.inf)
        self.gap_bottom = self.radius * (theta_bot - self.theta) if walls else np.full(self.n, np.inf)

    def scatter(self, values, fill=np.nan):
        """Per-active-disk values -> per-slot array (inactive slots get ``fill``)."""
        values = np.asarray(values)
        out = np.full((self.n_slots,) + values.shape[1:], fill, dtype=np.result_type(values, type(fill)))
        out[self.index] = values
        return out

    def tangent_frame(self):
        """(e_theta, e_phi) at each active disk, (n, 3) each (strip: -y_hat and x_hat)."""
        return self.frame_at(self.pos)

    def frame_at(self, pos):
        """(e_theta, e_phi) at embedded positions ``pos`` (n, 3), numpy."""
        return _bucketed(lambda x: _frame(self.surface, x), pos)


def _candidate_pairs(a: _Active, cutoff: float):
    """Unordered pairs (i < j, indices into the active disks) whose geodesic distance may be <= cutoff."""
    if a.n < 2:
        return np.zeros((0, 2), np.int64)
    return a.surface.host_close_pairs(a.pos, cutoff).astype(np.int64).reshape(-1, 2)


def _pairs(a: _Active, cutoff: float):
    """Pairs within geodesic distance ``cutoff``: (i, j, s, t_ij, t_ji, b) as numpy arrays (i < j)."""
    ij = _candidate_pairs(a, cutoff)
    i, j = ij[:, 0], ij[:, 1]
    if i.size == 0:
        empty = np.zeros((0, 3))
        return i, j, np.zeros(0), empty, empty, empty
    s, t_ij, t_ji, b = _bucketed(lambda x, y: _pair_geometry(a.surface, x, y), a.pos[i], a.pos[j])
    keep = s <= cutoff
    return i[keep], j[keep], s[keep], t_ij[keep], t_ji[keep], b[keep]


def _da(values, dims, units, long_name, coords=None):
    return xr.DataArray(values, dims=dims, coords=coords, attrs={"units": units, "long_name": long_name})


def _particle(a: _Active, values, units, long_name, fill=np.nan):
    return _da(a.scatter(values, fill), ("particle",), units, long_name)


# --- granular temperature -------------------------------------------------------------------------------------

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


# --- contacts and coordination --------------------------------------------------------------------------------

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


# --- pair correlation -----------------------------------------------------------------------------------------

def _accessible_band(a: _Active, margin: float):
    """(lo, hi) of the coordinate the centres are uniform in: z = cos(theta) on the sphere, y on the strip."""
    if not a.surface.walls:   # a closed surface: every level is open to the centres
        return a.surface.host_uniform_level(np.pi), a.surface.host_uniform_level(0.0)
    top, bot = a.theta_top + margin / a.radius, a.theta_bot - margin / a.radius
    return a.surface.host_uniform_level(bot), a.surface.host_uniform_level(top)


def _circle_inside(a: _Active, s, lo, hi):
    """Length of the geodesic circle of radius s about each disk that lies inside the accessible band [d].

    Sphere: the circle at angular radius alpha = s / R about n_i is z = cos(alpha) z_i + sin(alpha) rho_i cos(psi);
    the fraction of psi with lo <= z <= hi is (arccos(clip(l)) - arccos(clip(h))) / pi with
    l, h = (lo|hi - cos(alpha) z_i) / (sin(alpha) rho_i); the full circle has length 2 pi R sin(alpha).
    Strip: y = y_i + s cos(psi), full length 2 pi s.  ``s`` broadcasts against the disks (axis 0).
    """
    centre, spread, full = a.surface.host_circle_levels(a.theta[:, None], s)
    with np.errstate(invalid="ignore", divide="ignore"):
        low = np.clip((lo - centre) / spread, -1.0, 1.0)
        high = np.clip((hi - centre) / spread, -1.0, 1.0)
    return full * (np.arccos(low) - np.arccos(high)) / np.pi


def pair_correlation(state: State, params: Params, *, s_max: float = 5.0, bin_width: float = 0.05,
                     margin: float | None = None, quadrature: int = 8) -> xr.Dataset:
    """Pair correlation g(s) in geodesic arc length s, normalised by the finite band's geometry.

        g(s_k) = sum_i n_i(k) / [rho_0 sum_i A_i(k)],   rho_0 = (N - 1) / A_band',  A_i(k) = int_bin_k C_i(s) ds

    n_i(k): active partners of disk i with s_ij in bin k; C_i(s): length of the geodesic circle of radius s about
    disk i that lies inside the band the centres can occupy (the band shrunk by ``margin`` at each parallel,
    default half the mean diameter; A_band' its area).  C_i is exact (see :func:`_circle_inside`); the bin
    integral uses Gauss-Legendre quadrature with ``quadrature`` nodes.  The denominator is then exactly the
    expected count of N - 1 independent uniform points in the same band given disk i's actual position, so
    uniformly random centres give g = 1 in every bin, with no Monte Carlo noise, near the walls too.

    Returns a Dataset over ``s`` (bin centres): ``g``, ``pair_count`` (ordered pairs), ``expected_count``.
    """
    a = _Active(state, params)
    if not 0 < s_max <= math.pi * a.radius:
        raise ValueError(f"s_max = {s_max} must lie in (0, pi R] = (0, {math.pi * a.radius:.4g}] (geodesic circles "
                         "beyond pi R close up on the sphere, and wrap around the strip's period)")
    margin = 0.5 * float(np.mean(a.diameter)) if margin is None else float(margin)
    edges = np.arange(0.0, s_max + 0.5 * bin_width, bin_width)
    edges = edges[edges <= s_max + 1e-12]
    i, j, s, *_ = _pairs(a, s_max)
    counts = 2.0 * np.histogram(s, edges)[0]
    lo, hi = _accessible_band(a, margin)
    area = a.surface.host_level_area(lo, hi)
    nodes, weights = np.polynomial.legendre.leggauss(quadrature)
    half = 0.5 * np.diff(edges)
    mids = 0.5 * (edges[1:] + edges[:-1])
    s_nodes = (mids[:, None] + half[:, None] * nodes[None, :]).reshape(-1)
    inside = _circle_inside(a, s_nodes[None, :], lo, hi).sum(axis=0).reshape(mids.size, quadrature)
    shell = np.sum(inside * weights[None, :], axis=1) * half
    expected = (a.n - 1) / area * shell
    with np.errstate(invalid="ignore", divide="ignore"):
        g = counts / expected
    return xr.Dataset(
        {
            "g": _da(g, ("s",), "1", "pair correlation in geodesic arc length, finite-band normalised"),
            "pair_count": _da(counts, ("s",), "1", "ordered pairs of active disks in the bin"),
            "expected_count": _da(expected, ("s",), "1",
                                  "ordered pairs expected for uniform centres in the same band (exact)"),
        },
        coords={"s": ("s", mids, {"units": "d", "long_name": "geodesic distance (bin centre)"})},
        attrs={"bin_width": bin_width, "margin": margin, "normalisation": "exact per-disk circle-band overlap"},
    )


# --- bond-orientational order and defects ---------------------------------------------------------------------

def _boundary(a: _Active, wall_layer):
    """Disks within ``wall_layer`` of a parallel (default: one own diameter, i.e. the first row)."""
    layer = a.diameter if wall_layer is None else np.full(a.n, float(wall_layer))
    return (a.gap_top < layer) | (a.gap_bottom < layer)


def bond_order(state: State, params: Params, *, neighbor_factor: float = 1.25, wall_layer: float | None = None,
               neighbors: str = "cutoff") -> xr.Dataset:
    """Bond-orientational order psi_6 of each disk, bond angles in the local tangent frame.

        psi_6,i = (1 / n_i) sum_{j in N_i} exp(6 i alpha_ij),   alpha_ij = atan2(t_ij . e_phi, t_ij . e_theta)

    N_i (``neighbors="cutoff"``): active disks with geodesic distance s_ij < ``neighbor_factor`` (d_i + d_j) / 2;
    (``neighbors="voronoi"``): the Voronoi neighbours of :func:`defects`.  t_ij is the unit tangent at i of the
    geodesic to j, (e_theta, e_phi) the frame at i (strip: (-y, x)).  |psi_6,i| is frame independent; its phase
    depends on the frame (rotating a patch by beta in the tangent plane adds 6 beta).  Disks with no neighbour
    have NaN; with one neighbour |psi_6,i| = 1 trivially, so the cutoff form measures order only in dense
    packings (a random gas at area fraction 0.22 gives psi6_local ~ 0.8): use Voronoi neighbours there.
    Disks within ``wall_layer`` of a parallel (default one diameter) are flagged ``boundary`` and left out of
    the means.

    Returns a Dataset: per disk ``psi6_abs``, ``psi6_arg``, ``n_neighbors``, ``boundary``; scalars
    ``psi6_local`` = mean |psi_6,i| and ``psi6_global`` = |mean psi_6,i| over interior disks with neighbours.
    """
    a = _Active(state, params)
    if neighbors == "voronoi":
        i, j = _delaunay_edges(a).T
        if i.size:
            _, t_ij, t_ji, _ = _bucketed(lambda x, y: _pair_geometry(a.surface, x, y), a.pos[i], a.pos[j])
        else:
            t_ij = t_ji = np.zeros((0, 3))
    elif neighbors == "cutoff":
        dmax = float(a.diameter.max()) if a.n else 1.0
        i, j, s, t_ij, t_ji, _ = _pairs(a, neighbor_factor * dmax)
        near = s < neighbor_factor * 0.5 * (a.diameter[i] + a.diameter[j])
        i, j, t_ij, t_ji = i[near], j[near], t_ij[near], t_ji[near]
    else:
        raise ValueError(f"neighbors must be 'cutoff' or 'voronoi', not {neighbors!r}")
    e_theta, e_phi = a.tangent_frame()
    alpha_ij = np.arctan2(np.sum(t_ij * e_phi[i], -1), np.sum(t_ij * e_theta[i], -1))
    alpha_ji = np.arctan2(np.sum(t_ji * e_phi[j], -1), np.sum(t_ji * e_theta[j], -1))
    total = np.zeros(a.n, complex)
    np.add.at(total, i, np.exp(6j * alpha_ij))
    np.add.at(total, j, np.exp(6j * alpha_ji))
    count = np.bincount(i, minlength=a.n) + np.bincount(j, minlength=a.n)
    with np.errstate(invalid="ignore", divide="ignore"):
        psi = np.where(count > 0, total / np.maximum(count, 1), np.nan)
    boundary = _boundary(a, wall_layer)
    use = ~boundary & (count > 0)
    return xr.Dataset({
        "psi6_abs": _particle(a, np.abs(psi), "1", "|psi_6| of each disk"),
        "psi6_arg": _particle(a, np.angle(psi), "rad", "phase of psi_6 in the (e_theta, e_phi) frame"),
        "n_neighbors": _particle(a, count, "1", "Voronoi neighbours" if neighbors == "voronoi"
                                 else f"neighbours within {neighbor_factor} (d_i + d_j) / 2", fill=0),
        "boundary": _particle(a, boundary.astype(np.int8), "1", "disk within the wall layer (excluded)", fill=0),
        "psi6_local": _da(np.mean(np.abs(psi[use])) if use.any() else np.nan, (), "1",
                          "mean |psi_6| over interior disks"),
        "psi6_global": _da(np.abs(np.mean(psi[use])) if use.any() else np.nan, (), "1",
                           "|mean psi_6| over interior disks (frame dependent)"),
    }, attrs={"neighbor_factor": neighbor_factor, "neighbors": neighbors})


def _delaunay_edges(a: _Active):
    """Voronoi-neighbour pairs (i < j, unique): the edges of the Delaunay triangulation of the active disks.

    Sphere: the convex hull of the unit normals is the spherical Delaunay triangulation (the dual of
    scipy.spatial.SphericalVoronoi).  Strip: planar Delaunay of the disks and their images at x +- 2 pi R.
    """
    if a.n < 4:
        return np.zeros((0, 2), np.int64)
    edges = np.sort(a.surface.host_delaunay_edges(a.pos), axis=1)
    return np.unique(edges[edges[:, 0] != edges[:, 1]], axis=0).astype(np.int64).reshape(-1, 2)


def _delaunay_degree(a: _Active):
    """Number of Voronoi neighbours of each active disk (degree in the Delaunay triangulation)."""
    return np.bincount(_delaunay_edges(a).ravel(), minlength=a.n)


def defects(state: State, params: Params, *, wall_layer: float | None = None) -> xr.Dataset:
    """Topological defects: disks whose Voronoi cell has 5 or 7 sides (neighbours), walls treated apart.

        z_i^V = number of Voronoi neighbours (spherical Delaunay degree),  q_i = 6 - z_i^V

    Disks within ``wall_layer`` of a parallel (default one own diameter) have cells cut open by the empty caps
    beyond the walls: they are counted separately (``*_boundary``).  On the full sphere (no empty caps) the
    charges add to sum q_i = 6 chi = 12 (Euler); in a band interior counts depend on the packing.

    Returns a Dataset: per disk ``voronoi_neighbors`` and ``boundary``; counts ``n5``, ``n7``, ``n_other``
    (neither 5, 6 nor 7), ``charge`` sum q_i over interior disks, and ``n5_boundary``, ``n7_boundary``.
    """
    a = _Active(state, params)
    z = _delaunay_degree(a)
    boundary = _boundary(a, wall_layer)
    inner, outer = z[~boundary], z[boundary]
    count = lambda zz, k: _da(int(np.sum(zz == k)), (), "1", f"{k}-fold disks")  # noqa: E731
    return xr.Dataset({
        "voronoi_neighbors": _particle(a, z, "1", "Voronoi neighbours of each disk", fill=0),
        "boundary": _particle(a, boundary.astype(np.int8), "1", "disk within the wall layer", fill=0),
        "n5": count(inner, 5), "n7": count(inner, 7),
        "n_other": _da(int(np.sum((inner != 5) & (inner != 6) & (inner != 7))), (), "1",
                       "interior disks with neither 5, 6 nor 7 neighbours"),
        "charge": _da(int(np.sum(6 - inner)), (), "1", "sum of 6 - z over interior disks"),
        "n5_boundary": count(outer, 5), "n7_boundary": count(outer, 7),
        "n_interior": _da(int(inner.size), (), "1", "interior disks"),
    })


# --- contact stress -------------------------------------------------------------------------------------------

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


# --- from files -----------------------------------------------------------------------------------------------

def _dataset(ds_or_path) -> xr.Dataset:
    if isinstance(ds_or_path, xr.Dataset):
        return ds_or_path

    return open_sphere_md(os.fspath(ds_or_path))


def _value(ds: xr.Dataset, name, default=None):
    """A model option: a scalar variable or coordinate (a selected sweep member) first, else the attribute."""
    if name in ds.variables and ds[name].ndim == 0:
        return ds[name].values.item()
    return ds.attrs.get(name, default)


def params_from_dataset(ds_or_path) -> Params:
    """The Params of a run file (or of one sweep member selected with ``.isel``): options from its attributes."""
    ds = _dataset(ds_or_path)
    defaults = Params()
    leaves = {}
    for name in LEAF_NAMES:
        value = _value(ds, name)
        if value is None:
            leaves[name] = getattr(defaults, name)
        elif name == "latitude":
            leaves[name] = latitude_of_attrs({"latitude": value}, defaults.latitude)
        else:
            leaves[name] = float(value)
    return static_params_from_attrs(ds.attrs).replace(**leaves)


def state_from_dataset(ds_or_path, record: int | None = None) -> State:
    """The final State of a run file, or (``record`` = time index) the positions of one trajectory record.

    A trajectory stores positions only: that State's velocities are NaN, so a velocity-dependent observable
    (granular temperature, contact stress) of it is NaN rather than silently wrong.
    """
    ds = _dataset(ds_or_path)
    active = ds["active"].values.astype(bool) if "active" in ds else None
    diameter = ds["diameter"].values if "diameter" in ds else None
    mass = ds["mass"].values if "mass" in ds else None
    if record is None:
        fields = [ds[v].values for v in ("theta", "phi", "v_theta", "v_phi")]
    else:
        if "trajectory_theta" not in ds:
            raise ValueError("this file holds no trajectory (run with --trajectory)")
        theta = ds["trajectory_theta"].isel(time=record).values
        nan = np.full_like(theta, np.nan, dtype=np.float64)
        fields = [theta, ds["trajectory_phi"].isel(time=record).values, nan, nan]
    return make_state(*(np.asarray(f, np.float64) for f in fields), active=active, diameter=diameter, mass=mass,
                      dtype=jnp.zeros(()).dtype)


def _scalars(ds: xr.Dataset, prefix=""):
    return {prefix + k: v for k, v in ds.data_vars.items() if v.ndim == 0}


def analyze(ds_or_path, **options) -> xr.Dataset:
    """Every observable of a run file's final state in one Dataset (scalars, per-disk arrays, g(s), stress).

    ``options`` are passed on by prefix: ``g_*`` to :func:`pair_correlation` (e.g. ``g_s_max=4``), ``t_*`` to
    :func:`granular_temperature`, ``psi_*`` to :func:`bond_order`, ``wall_layer`` to bond order and defects.
    """
    ds = _dataset(ds_or_path)
    params, state = params_from_dataset(ds), state_from_dataset(ds)
    pick = lambda p: {k[len(p):]: v for k, v in options.items() if k.startswith(p)}  # noqa: E731
    layer = {"wall_layer": options["wall_layer"]} if "wall_layer" in options else {}
    temp = granular_temperature(state, params, **pick("t_"))
    coord = coordination(state, params)
    order = bond_order(state, params, **pick("psi_"), **layer)
    topo = defects(state, params, **layer)
    stress = contact_stress(state, params)
    g = pair_correlation(state, params, **pick("g_"))
    out = xr.Dataset({
        "granular_temperature": temp["granular_temperature"],
        **_scalars(coord), **_scalars(order), **_scalars(topo),
        "contact_stress": stress["stress"], "contact_pressure": stress["pressure"],
        "coordination": coord["coordination"], "wall_contacts": coord["wall_contacts"],
        "psi6_abs": order["psi6_abs"], "voronoi_neighbors": topo["voronoi_neighbors"],
        "boundary": topo["boundary"], "g": g["g"],
    })
    out.attrs.update({k: v for k, v in ds.attrs.items() if k in ("radius", "latitude", "n", "flat", "status")})
    return out


def structure_series(ds_or_path, *, neighbor_factor: float = 1.25, wall_layer: float | None = None) -> xr.Dataset:
    """Position-only observables on every trajectory record of a run file written with ``--trajectory``.

    Over ``time``: ``mean_coordination`` (Z), ``psi6_local``, ``n5``, ``n7`` (interior), as defined in
    :func:`coordination`, :func:`bond_order` and :func:`defects`.
    """
    ds = _dataset(ds_or_path)
    params = params_from_dataset(ds)
    rows = []
    for k in range(ds.sizes["time"]):
        state = state_from_dataset(ds, record=k)
        coord = coordination(state, params)
        order = bond_order(state, params, neighbor_factor=neighbor_factor, wall_layer=wall_layer)
        topo = defects(state, params, wall_layer=wall_layer)
        rows.append([float(coord["mean_coordination"]), float(order["psi6_local"]), int(topo["n5"]), int(topo["n7"])])
    rows = np.asarray(rows, dtype=np.float64).reshape(-1, 4)
    names = [("mean_coordination", "mean disk-disk contacts per disk"), ("psi6_local", "mean |psi_6| (interior)"),
             ("n5", "interior 5-fold disks"), ("n7", "interior 7-fold disks")]
    return xr.Dataset({name: _da(rows[:, c], ("time",), "1", long) for c, (name, long) in enumerate(names)},
                      coords={"time": ds["time"]})
