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

from sphere_md.analysis.dynamics import contact_stress, coordination, granular_temperature
from sphere_md.analysis.files import analyze, params_from_dataset, state_from_dataset, structure_series
from sphere_md.analysis.structure import bond_order, defects, pair_correlation

__all__ = [
    "analyze", "bond_order", "contact_stress", "coordination", "defects", "granular_temperature",
    "pair_correlation", "params_from_dataset", "state_from_dataset", "structure_series",
]
