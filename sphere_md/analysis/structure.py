"""Structure from the positions: the pair correlation g(s) (finite-band normalisation exact per disk), the bond
order psi_6 and the Voronoi (Delaunay) defects."""

from __future__ import annotations

import math

import numpy as np
import xarray as xr

from sphere_md.analysis.geometry import _Active, _bucketed, _da, _pair_geometry, _pairs, _particle
from sphere_md.params import Params
from sphere_md.state import State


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
